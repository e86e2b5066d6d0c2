"""``uanoa-deploy``: install the companion as a service, export its policy, check the vehicle before launch.

    sudo uanoa-deploy install --config companion.toml
    uanoa-deploy install --config companion.toml --root /tmp/boat-image        # into a folder
    uanoa-deploy export --checkpoint runs/uanoa/final.pt --format torchscript --out uanoa.ts
    uanoa-deploy preflight --config /etc/uanoa/companion.toml
    uanoa-deploy preflight --connect tcp:127.0.0.1:5760 --checkpoint uanoa.ts

Exit status: 0 success, 1 a check failed or install refused, 2 a bad option or config file.
See docs/deployment.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from companion.help_format import DefaultsHelpFormatter, baud_rate, mavlink_id, positive_float
from companion.link import connection_problem
from companion.policy_runtime import POLICY_NAMES
from sim.cli_paths import output_file

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uanoa-deploy", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="\n\n".join(__doc__.split("\n\n")[1:]))
    sub = p.add_subparsers(dest="command", required=True)

    def command(name: str, text: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=text, description=text[0].upper() + text[1:] + ".",
                              formatter_class=DefaultsHelpFormatter)

    s = command("install", "validate the config, write it, the systemd unit and the service user entry")
    s.add_argument("--config", required=True, help="companion config (TOML, see docs/deployment.md)")
    s.add_argument("--root", help="write under this folder instead of / (never touches the real /etc)")
    s.add_argument("--force", action="store_true", help="replace existing files whose content differs")

    s = command("export", "write a checkpoint as a self-contained TorchScript (or ONNX) decision net")
    s.add_argument("--checkpoint", required=True, help="checkpoint written by uanoa-train (.pt)")
    s.add_argument("--format", choices=("torchscript", "onnx"), default="torchscript",
                   help="TorchScript runs with torch alone; ONNX needs the onnx package")
    s.add_argument("--out", type=output_file(example="uanoa.ts"),
                   help="output file (default: beside the checkpoint, with .ts or .onnx; for a shipped "
                        "checkpoint of policies/pretrained/, in the current folder)")

    s = command("preflight", "PASS/FAIL checks against the live vehicle before the first launch")
    s.add_argument("--connect", help="pymavlink connection string (default: [link] connection of --config)")
    s.add_argument("--config", help="companion config: sysids, policy, checkpoint, link")
    s.add_argument("--checkpoint", help="checkpoint or TorchScript file to load (default: the config's)")
    s.add_argument("--policy", choices=POLICY_NAMES, help="policy name (default: the config's, else uanoa)")
    s.add_argument("--baud", type=baud_rate, help="serial baud rate (default: the config's, else 921600)")
    s.add_argument("--sysid", type=mavlink_id, help="the companion's sysid (default: the config's, else 255)")
    s.add_argument("--timeout", type=positive_float, default=10.0,
                   help="longest time (s) spent listening to the vehicle")
    return p


def _install(args) -> int:
    from companion.deploy.config import ConfigError
    from companion.deploy.install import InstallError, install
    from companion.deploy.systemd import UNIT_NAME, enable_commands

    try:
        planned = install(args.config, args.root, args.force)
    except ConfigError as exc:
        print(f"uanoa-deploy install: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (InstallError, OSError) as exc:
        print(f"uanoa-deploy install: {exc}", file=sys.stderr)
        return EXIT_FAIL
    words = {"new": "written", "unchanged": "unchanged", "differs": "replaced"}
    for p in planned:
        print(f"{words[p.status]:<10} {p.path}")
    if args.root:
        print(f"\nInstalled under {args.root}; copy its etc/ onto the boat's /, then run there:")
    else:
        print(f"\nTo create the user, enable {UNIT_NAME} and start it now:")
    for cmd in enable_commands():
        print(f"  {cmd}")
    print("Before the first launch run `uanoa-deploy preflight --config /etc/uanoa/companion.toml` with the "
          "service stopped.")
    return EXIT_OK


def _export(args) -> int:
    from companion.deploy.export import ExportError, export
    from policies.checkpoint import CheckpointError

    import torch

    torch.set_num_threads(1)
    try:
        out = export(args.checkpoint, args.format, args.out)
    except CheckpointError as exc:  # the file given is no checkpoint: a bad option
        print(f"uanoa-deploy export: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except ExportError as exc:
        print(f"uanoa-deploy export: {exc}", file=sys.stderr)
        return EXIT_FAIL
    print(f"wrote {out} ({Path(out).stat().st_size / 1e6:.2f} MB, {args.format})")
    if args.format == "torchscript":
        print("use it as [policy] checkpoint, or load it with companion.deploy.export.TorchScriptPolicy.load")
    return EXIT_OK


def _preflight(args) -> int:
    from companion.deploy.config import ConfigError, load_config
    from companion.deploy.preflight import PreflightOptions, report, run_preflight

    kw: dict = {}
    if args.config:
        try:
            cfg = load_config(args.config)
        except ConfigError as exc:
            print(f"uanoa-deploy preflight: {exc}", file=sys.stderr)
            return EXIT_USAGE
        kw = dict(connection=cfg.connection, baud=cfg.baud, companion_sysid=cfg.companion_sysid,
                  companion_compid=cfg.companion_compid, vehicle_sysid=cfg.vehicle_sysid,
                  vehicle_compid=cfg.vehicle_compid, policy=cfg.policy, checkpoint=cfg.checkpoint,
                  signing_key=cfg.signing_key, max_range_m=cfg.max_range_m)
    for key, value in (("connection", args.connect), ("baud", args.baud), ("companion_sysid", args.sysid),
                       ("policy", args.policy), ("checkpoint", args.checkpoint)):
        if value is not None:
            kw[key] = value
    if "connection" not in kw:
        print("uanoa-deploy preflight: give --connect CONN or --config FILE", file=sys.stderr)
        return EXIT_USAGE
    problem = connection_problem(kw["connection"])
    if problem:  # as the companion would refuse it, before waiting on a link that cannot open
        print(f"uanoa-deploy preflight: --connect: {problem}", file=sys.stderr)
        return EXIT_USAGE
    results = run_preflight(PreflightOptions(timeout_s=args.timeout, **kw))
    print(report(results))
    return EXIT_OK if all(r.ok for r in results) else EXIT_FAIL


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return {"install": _install, "export": _export, "preflight": _preflight}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
