"""Write a copy of a scenario with other laser settings: the sensor studies of docs/EXPERIMENTS.md.

The copy keeps every line of the source file and sets the named ``[sensors]`` keys (the schema of
``sim.scenario``; see docs/scenarios.md); its ``name`` gets a suffix. For example the 50 m laser and
the full-circle fan of docs/EXPERIMENTS.md::

    python scripts/scenario_variant.py advanced --set laser_range_m=50.0 --suffix r50 --out runs/exp/advanced_r50.toml
    python scripts/scenario_variant.py train --set laser_rays=25 --set laser_span_deg=360 --suffix 360 \\
        --out runs/exp/train_360.toml

The copy is loaded once to check it; train and evaluate on it with ``--scenario PATH``.
"""

from __future__ import annotations

import argparse
import re
import sys
import tomllib
from pathlib import Path

from sim.scenario import SCHEMA, ScenarioError, load_scenario


def variant_text(source_text: str, settings: dict[str, str], suffix: str) -> str:
    """``source_text`` with ``settings`` (key → TOML value) in its [sensors] table and ``name`` suffixed."""
    sensors = tomllib.loads(source_text).get("sensors", {})
    lines = source_text.splitlines()
    for key in settings:
        if key in sensors:  # drop the source's own line for the key
            lines = [ln for ln in lines if not re.match(rf"\s*{re.escape(key)}\s*=", ln)]
    if not any(ln.strip() == "[sensors]" for ln in lines):
        lines += ["", "[sensors]"]
    at = next(i for i, ln in enumerate(lines) if ln.strip() == "[sensors]") + 1
    lines[at:at] = [f"{k} = {v}" for k, v in settings.items()]
    name = tomllib.loads(source_text).get("name")
    if name is not None:
        lines = [re.sub(r'^name\s*=\s*".*"', f'name = "{name}_{suffix}"', ln) for ln in lines]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario", help="shipped scenario name or .toml path to copy")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help=f"a [sensors] key and its TOML value, e.g. laser_range_m=50; keys: {sorted(SCHEMA['sensors'])}")
    ap.add_argument("--suffix", required=True, help="appended to the scenario's name (e.g. r50)")
    ap.add_argument("--out", required=True, help="the .toml file to write")
    args = ap.parse_args(argv)
    settings = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or key.strip() not in SCHEMA["sensors"]:
            ap.error(f"--set {item!r}: give KEY=VALUE with KEY one of {sorted(SCHEMA['sensors'])}")
        settings[key.strip()] = value.strip()
    if not settings:
        ap.error("give at least one --set KEY=VALUE")
    try:
        text = variant_text(Path(load_scenario(args.scenario).source).read_text(), settings, args.suffix)
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        load_scenario(str(out))
    except (ScenarioError, tomllib.TOMLDecodeError, OSError) as exc:
        Path(args.out).unlink(missing_ok=True)
        print(f"scenario_variant.py: {exc}; nothing written", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
