"""The tables of docs/beyond.md: claim 2 over the shipped ``beyond_*`` sweeps, the paper's arm and the Panda.

    python -m ftclab.dev.beyond [--runs-dir DIR] [--arm paper|panda]   # runs the sweeps, prints markdown

Each sweep's campaign is run (or resumed: points already done are not run again) with the CLI, and
judged by :mod:`ftclab.studies.paper.realism` and written as ``ftclab reproduce`` writes it
(:func:`ftclab.studies.paper.realism_section.study_lines`). The paper's arm's five take about 2 min on 2 cores, the
Panda's five about 2 min more once the 7-joint kernels are compiled (the first run compiles them:
~40 s per worker process).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from ftclab.studies.paper.jobs import STUDIES
from ftclab.studies.paper.realism_section import study_lines, study_result

ROOT = Path(__file__).resolve().parents[3]
#: The paper's 2-link arm (base scenarios/fault_baselines.toml) and the Panda (panda_fault_baselines.toml).
ARMS = {"paper": tuple(s.key for s in STUDIES if s.arm == "paper arm"),
        "panda": tuple(s.key for s in STUDIES if s.arm == "Panda")}


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    runs = Path(args[args.index("--runs-dir") + 1]) if "--runs-dir" in args else ROOT / "runs"
    arm = args[args.index("--arm") + 1] if "--arm" in args else None
    if arm is not None and arm not in ARMS:
        sys.stderr.write(f"error: --arm: {arm!r} is not one of {', '.join(ARMS)}\n")
        return 2
    names = ARMS[arm] if arm else ARMS["paper"] + ARMS["panda"]
    exe = Path(sys.executable).parent / "ftclab"
    for name in names:
        f = ROOT / "scenarios" / "sweeps" / f"{name}.toml"
        p = subprocess.run([str(exe), "sweep", str(f), "--runs-dir", str(runs), "--json", "-q"], capture_output=True,
                           text=True)
        if p.returncode != 0:
            sys.stderr.write(p.stderr)
            return p.returncode
        res = json.loads(p.stdout)
        cdir = Path(res["dir"])
        study = next(s for s in STUDIES if s.key == name)
        print(f"### {name}\n\n" + "\n".join(study_lines(study_result(study, cdir))) + "\n")
        sys.stderr.write(f"{name}: {res.get('points')} points, {res.get('wall_time', 0.0):.0f} s wall\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
