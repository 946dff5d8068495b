"""JSON Schemas of the run folder's JSON files (manifest.json, graph.json), and the check the readers use.

The schemas say what each file holds, for people and for other tools (``python -m jsonschema``, any
JSON Schema validator); the readers in :mod:`stmcl.run` validate every file with them on reading, then
check what a schema cannot say (a window and its weights agree, an edge's hubs exist).
"""

from __future__ import annotations

import json
import math
from functools import lru_cache
from importlib import resources

__all__ = ["schema", "validate"]

NAMES = ("manifest", "graph")


@lru_cache(maxsize=None)
def schema(name: str) -> dict:
    """The JSON Schema of RUN/<name>.json ('manifest' or 'graph')."""
    if name not in NAMES:
        raise ValueError(f"no schema named {name!r}; there are {', '.join(NAMES)}")
    return json.loads(resources.files(__name__).joinpath(f"{name}.schema.json").read_text(encoding="utf-8"))


@lru_cache(maxsize=None)
def _validator(name: str):
    from jsonschema import Draft202012Validator  # jsonschema: ~0.05 s to import, not needed at start-up

    return Draft202012Validator(schema(name))


@lru_cache(maxsize=None)
def _fast_validator(name: str):
    """jsonschema-rs's validator of the same schema: ~200× jsonschema's speed on a library's graph.json (1.3 s
    → 7 ms on a tenth of bandai-namco-2's), which every later stage reads. Only its yes is used; a no is
    explained by jsonschema's best_match, whose messages the errors quote."""
    import jsonschema_rs  # jsonschema_rs: not needed at start-up (~4 ms to import)

    return jsonschema_rs.validator_for(schema(name))


def _where(path) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _non_finite(obj, path=()):
    """The path of the first NaN or infinity in obj (Python's json reads them), or None."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return path
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for key, value in items:
        found = _non_finite(value, path + (key,))
        if found is not None:
            return found
    return None


def validate(obj, name: str, file, error) -> None:
    """``error`` (an exception class) naming the file, the field and what it must be, when ``obj`` is not
    what schema ``name`` describes, or holds a number that is not finite."""
    from jsonschema.exceptions import best_match  # jsonschema: ~0.05 s to import, not needed at start-up

    if not isinstance(obj, dict):
        raise error(f"{file}: not a {name} file written by stmcl (a JSON object was expected)")
    bad = None if _fast_validator(name).is_valid(obj) else best_match(_validator(name).iter_errors(obj))
    if bad is not None:
        path = list(bad.absolute_path)
        top = schema(name)["properties"].get(path[0], {}) if path else {}
        value = json.dumps(bad.instance)[:80]
        if len(path) == 1 and "description" in top:  # a field of the file: say what it must be
            raise error(f"{file}: {path[0]!r} must be {top['description']}, not {value}")
        if bad.validator == "required":
            missing = bad.message.split("'")[1] if "'" in bad.message else bad.message
            where = _where(path)
            raise error(f"{file}: {where + ' is malformed: it ' if where else ''}has no {missing!r}"
                        f"{'; was it written by stmcl?' if not path else ''}")
        raise error(f"{file}: {_where(path) or 'the file'}: {bad.message[:200]}")
    where = _non_finite(obj)
    if where is not None:
        raise error(f"{file}: {_where(where)}: numbers must be finite, not NaN or infinity")
