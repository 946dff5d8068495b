"""``stmcl devices``: OpenCL platforms and devices, whether stmcl's kernels build on each, and the default."""

import json
import os

import click


@click.command("devices")
@click.option("--json", "as_json", is_flag=True, help="Print the list as JSON on stdout.")
def command(as_json):
    """List OpenCL devices (ids as --device and PYOPENCL_CTX take them), build every kernel on each, and
    say which device `--engine auto` takes (the first that builds, GPUs first)."""
    from stmcl.engine import opencl_devices  # pyopencl: ~0.1 s, not for every other command's start-up

    devices = opencl_devices.list_devices()
    default = _probe_all(devices)
    if as_json:
        click.echo(json.dumps({"devices": devices, "default": default and default["label"],
                               "default_id": default and default["id"],
                               "engine": "opencl" if default else "numpy"}, indent=2))
        return
    if not devices:
        click.echo(f"no OpenCL platform found: stmcl will use the numpy engine; {opencl_devices.HOW_TO_GET_OPENCL}")
        return
    for d in devices:
        builds = "kernels build" if d["builds"] else f"kernels DO NOT BUILD: {d['build_error']}"
        click.echo(f"{d['id']:>5}  {d['type']:<4} {d['device']}  [{d['platform']}, {d['release']}]  "
                   f"{d['compute_units']} CU, {d['global_memory_mib']} MiB, max alloc {d['max_alloc_mib']} MiB, "
                   f"fp64 {'yes' if d['fp64'] else 'no'}; {builds}")
    if default:
        click.echo(f"default: {default['id']} {default['label']}" + (" (PYOPENCL_CTX)" if default["env"] else ""))
    else:
        click.echo(f"default: none builds, so stmcl uses the numpy engine; {opencl_devices.HOW_TO_GET_OPENCL}")


def _probe_all(devices: list[dict]) -> dict | None:
    """Build on every device (each entry gets "builds" and "build_error"); the device `--engine auto`
    takes: PYOPENCL_CTX's if set, else the first of the default order that builds (None: numpy)."""
    from stmcl.engine import opencl_devices  # as in command()
    from stmcl.engine.opencl import probe_build  # the OpenCL engine and its kernels: ~0.01 s, for this command only

    found = dict(opencl_devices.all_devices())
    for d in devices:
        d["build_error"] = probe_build(found[d["id"]])
        d["builds"] = d["build_error"] is None
    by_id = {d["id"]: d for d in devices}
    if os.environ.get("PYOPENCL_CTX"):
        try:
            chosen = [opencl_devices.device_id(opencl_devices.select_device(None))]
        except opencl_devices.EngineError:
            chosen = []
    else:
        chosen = [i for i, _ in opencl_devices.default_order() if by_id[i]["builds"]]
    if not chosen or chosen[0] not in by_id:
        return None
    d = by_id[chosen[0]]
    return {"id": d["id"], "label": f"{d['platform']} / {d['device']}", "env": bool(os.environ.get("PYOPENCL_CTX"))}
