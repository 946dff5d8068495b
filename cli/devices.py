"""``stmcl devices``: OpenCL platforms and devices, with memory and compute units."""

import json

import click

from stmcl.engine import opencl_devices


@click.command("devices")
@click.option("--json", "as_json", is_flag=True, help="Print the list as JSON on stdout.")
def command(as_json):
    """List OpenCL devices (ids as --device and PYOPENCL_CTX take them)."""
    devices = opencl_devices.list_devices()
    if as_json:
        click.echo(json.dumps({"devices": devices, "default": _default()}, indent=2))
        return
    if not devices:
        click.echo("no OpenCL platform found: stmcl will use the numpy engine")
        return
    for d in devices:
        click.echo(f"{d['id']:>5}  {d['type']:<4} {d['device']}  [{d['platform']}]  "
                   f"{d['compute_units']} CU, {d['global_memory_mib']} MiB, max alloc {d['max_alloc_mib']} MiB, "
                   f"fp64 {'yes' if d['fp64'] else 'no'}")
    click.echo(f"default: {_default()}")


def _default():
    try:
        dev = opencl_devices.select_device(None)
        return f"{dev.platform.name.strip()} / {dev.name.strip()}"
    except Exception as exc:  # no device: say so in the listing
        return f"none ({exc})"
