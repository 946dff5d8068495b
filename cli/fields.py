"""click options built from a stage's options dataclass (:mod:`stmcl.option_fields`): each option's name, default,
help and kind are declared once, on the field."""

from dataclasses import fields

import click

from stmcl.option_fields import default_of, flag_of, option_spec

from .numbers import integer, number

def _type(spec):
    lo, hi = spec.bounds or (None, None)
    if spec.kind == "integer":
        return integer(lo, hi)
    if spec.kind == "number":
        return number(lo, hi, min_open=spec.min_open)
    if spec.kind == "number-or-inf":
        return number(unlimited=True)
    if spec.kind == "file":
        return click.Path(dir_okay=False)
    if spec.kind == "choice":
        return click.Choice(list(spec.choices))
    return None  # text: click's string


def field_options(cls, names: list[str]):
    """A decorator adding the click options of ``cls``'s fields ``names``, in that order (as --help lists them);
    each passes its value under the field's name."""
    by_name = {f.name: f for f in fields(cls)}

    def decorate(command):
        for name in reversed(names):  # click lists options in the order the decorators are written
            command = _click_option(by_name[name])(command)
        return command

    return decorate


def _click_option(f):
    spec = option_spec(f)
    flag = flag_of(f)
    names = ([spec.short] if spec.short else []) + [flag]
    kw = {"default": default_of(f), "help": spec.help}
    if spec.metavar:
        kw["metavar"] = spec.metavar
    if spec.show_default:
        kw["show_default"] = True
    if spec.kind == "flag":
        return click.option(*names, f.name, is_flag=True, **kw)
    if spec.kind == "switch":
        return click.option(f"{flag}/--no-{flag[2:]}", f.name, **kw)
    return click.option(*names, f.name, type=_type(spec), **kw)


__all__ = ["field_options"]
