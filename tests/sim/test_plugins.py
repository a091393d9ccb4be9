"""Controller plugins (docs/controllers.md): the @controller API that the built-in laws use too.

Checked against independent references: laws written again from scratch in a plugin file give the
built-ins' signals (the built-ins are themselves written with the API, so this tests the loading,
compiling and calling path of a user's file); the example plugin's reaching time is the analytic
one; a Dask cluster's workers, which never see the user's files, give the same metrics as local
processes. Every error path is one line, exit 2, and writes nothing to runs/.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import ftclab
from ftclab.errors import PluginError
from helpers import ftclab_process as _cli, minimal, run_data, single_error

ROOT = Path(__file__).resolve().parents[2]
COPIES = ROOT / "tests" / "data" / "plugins" / "copies.py"
EXAMPLE = ROOT / "examples" / "ismc.py"
EXAMPLE_TOML = ROOT / "examples" / "ismc.toml"


def _fault_case(mode: str, controllers: dict) -> dict:
    return minimal(sim={"duration": 2.0, "mode": mode}, disturbance={"kind": "paper_eq40"},
                   faults=[{"joint": 1, "kind": "additive_acceleration", "expression": "15*sin(q1*q2)",
                            "start": 0.5},
                           {"joint": 2, "kind": "additive_acceleration", "expression": "-0.2*u2", "start": 0.5}],
                   controllers=controllers)


# ----------------------------------------------------------------------------- the same law, twice


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_a_plugin_equal_to_a_builtin_law_gives_its_signals(mode: str) -> None:
    # The issue asks for 1e-12; the copies perform the same IEEE operations in the same order, and
    # the kernel calls both through the same native interface, so they agree to the bit.
    ftclab.load_plugin(COPIES)
    pairs = {"computed_torque": "ct_copy", "ntsmc": "ntsmc_copy", "inftsmc": "inftsmc_copy"}
    r = run_data(_fault_case(mode, {name: {} for pair in pairs.items() for name in pair}))
    for builtin, copy in pairs.items():
        a, b = r[builtin][0], r[copy][0]
        assert a.status == b.status == "ok"
        assert list(a.signals) == list(b.signals)
        for key in a.signals:
            assert np.max(np.abs(a.signals[key] - b.signals[key])) <= 1e-12, (builtin, key)
        assert r[builtin][1]["overall"] == r[copy][1]["overall"]


def test_the_example_plugin_reaches_its_boundary_layer_when_theory_says() -> None:
    # On an exact model ṡ = -K sign(s) outside |s| <= φ: the layer is reached at (|s(0)| - φ) / K and
    # never left. s(0) = ė(0) + 2λ e(0) (the integral starts at 0), read from the log's first row.
    ftclab.load_plugin(EXAMPLE)
    K, phi = 20.0, 0.05
    d = minimal(sim={"duration": 1.0}, controllers={"ismc": {"K": K, "phi": phi, "lam": [6.0, 4.0]}})
    res, _ = run_data(d)["ismc"]
    s = res.signals["s"]
    e, ed = res.signals["e"][0], res.signals["e_dot"][0]
    assert np.allclose(s[0], ed + 2 * np.array([6.0, 4.0]) * e, rtol=0, atol=1e-12)
    t = res.t
    for j in range(2):
        s0 = abs(s[0, j])
        assert s0 > 10 * phi  # a real reaching phase (the reference starts away from q0 = 0)
        inside = np.abs(s[:, j]) <= phi * (1 + 1e-9)
        first = int(np.argmax(inside))
        t_theory = (s0 - phi) / K
        assert abs(t[first] - t_theory) <= 1e-3 + 1e-9  # the log's resolution: 1 ms
        assert inside[first:].all()
    # the state signal is the integral of the error: trapezoid rule on the 1 ms log agrees to O(dt²)
    z = res.signals["e_int"]
    trap = np.concatenate([[0.0], np.cumsum(0.5 * (res.signals["e"][1:, 0] + res.signals["e"][:-1, 0]) * np.diff(t))])
    assert np.max(np.abs(z[:, 0] - trap)) < 1e-5


def test_the_shipped_example_runs_from_the_cli_and_keeps_its_code(tmp_path: Path) -> None:
    p = _cli("run", EXAMPLE_TOML, "--plugin", EXAMPLE, "--set", "sim.duration=0.5", "--runs-dir", tmp_path / "runs",
             "--json", "-q", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    run_dir = Path(out["dir"]) if "dir" in out else next((tmp_path / "runs").iterdir())
    copy = run_dir / "plugins" / "ismc.py"
    assert copy.read_bytes() == EXAMPLE.read_bytes()
    manifest = json.loads((run_dir / "manifest.json").read_text())
    (entry,) = manifest["plugins"]
    assert entry == {"file": "plugins/ismc.py", "sha256": hashlib.sha256(EXAMPLE.read_bytes()).hexdigest(),
                     "controllers": ["ismc"], "source": str(EXAMPLE.resolve())}
    # the run reads back with the plugin's own signals, through the public reader
    sig = ftclab.open_run(run_dir).signals("ismc")
    assert sig["s"].shape == sig["e_int"].shape == (501, 2)
    assert "plugins" not in json.loads((run_dir / "manifest.json").read_text())["controllers"]


def test_plugin_parameters_validate_and_override_like_builtin_gains(tmp_path: Path, cli) -> None:
    # in this process (the example is loaded in-process by other tests too: the reaching-time one, and
    # tests/sim/test_robots.py): what main prints and returns is what a process would
    runs = tmp_path / "runs"
    p = cli("run", EXAMPLE_TOML, "--plugin", EXAMPLE, "--set", "controllers.ismc.K=-1", "--runs-dir", runs)
    single_error(p.code, p.err, "examples/ismc.toml", "controllers.ismc.K", "K = -1 is outside its valid range (0, inf)")
    p = cli("validate", EXAMPLE_TOML, "--plugin", EXAMPLE, "--set", "controllers.ismc.lam=[1.0, 2.0, 3.0]")
    single_error(p.code, p.err, "controllers.ismc.lam", "needs one value per joint (2), got 3")
    p = cli("validate", EXAMPLE_TOML, "--plugin", EXAMPLE, "--set", "controllers.ismc.lam=[1.0, -2.0]")
    single_error(p.code, p.err, "controllers.ismc.lam.1", "outside its valid range")
    p = cli("validate", EXAMPLE_TOML, "--plugin", EXAMPLE, "--set", "controllers.ismc.lam=3")
    assert p.code == 0, p.err
    assert not runs.exists()


def test_ftclab_controllers_lists_every_law_with_its_parameters(tmp_path: Path) -> None:
    p = _cli("controllers", "--plugin", EXAMPLE, "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    listed = json.loads(p.stdout)
    from ftclab.sim.registry import builtins

    for name, spec in builtins().items():
        assert listed[name]["source"] == "built-in"
        assert [q["name"] for q in listed[name]["params"]] == list(spec.param_names)
        assert [q["range"] for q in listed[name]["params"]] == [q.range_text() for q in spec.params]
    assert listed["ismc"]["source"] == str(EXAMPLE.resolve())
    assert listed["ismc"]["signals"] == ["s", "e_int"]
    assert [q["per_joint"] for q in listed["ismc"]["params"]] == [True, False, False]
    # each logged signal with its unit: the built-ins' as ftclab.sim.signals declares them, the example
    # plugin's from its own formulas (s = ė + 2λe + λ²∫e: rad/s; ∫e dt: rad s)
    from ftclab.sim.signals import LAMBDA_HAT, RHO_HAT, THETA1, THETA2

    def units(law: str) -> list[tuple[str, str]]:
        return [(r["name"], r["unit"]) for r in listed[law]["signal_records"]]

    assert units("inftsmc_redundant") == [(x.name, x.unit) for x in (THETA1, THETA2, LAMBDA_HAT, RHO_HAT)]
    assert units("sta") == [("s", "rad/s"), ("w", "rad/s²")]
    assert units("ismc") == [("s", "rad/s"), ("e_int", "rad s")]
    assert all(listed[law]["signals"] == [r["name"] for r in listed[law]["signal_records"]] for law in listed)
    text = _cli("controllers", cwd=tmp_path).stdout
    assert "inftsmc  (built-in)" in text and "zeta" in text and "(16), (19)" in text and "ismc" not in text
    inftsmc = text.split("inftsmc_redundant  (built-in)")[0]
    assert re.search(r"^    theta1 +n +rad s +ϑ1 = σ1", inftsmc, re.M), inftsmc
    assert re.search(r"^    lambda_hat +1 or n +1 +Λ̂", inftsmc, re.M), inftsmc


# ----------------------------------------------------------------------------- every error path


BAD = {
    "import_fails": ("x = 1\nraise RuntimeError('boom')\n", ["fails to import (line 2): RuntimeError: boom"]),
    "syntax": ("def f(:\n", ["fails to import (line 1): SyntaxError"]),
    "no_law": ("X = 1\n", ["defines no controller"]),
    "signature": ("""
        from ftclab import controller
        @controller("bad_sig")
        def bad_sig(t, q, qd, qr, qdr, qddr, M, h, z, p, u):
            pass
        """, ["controller 'bad_sig' (bad_sig)", "wrong signature", "it must take (t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz)"]),
    "default_out_of_range": ("""
        from ftclab import Param, controller
        @controller("bad_param", params={"k": Param(-1.0, gt=0.0)})
        def bad_param(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
            pass
        """, ["controller 'bad_param'", "parameter 'k': default -1.0 is not a number in (0, inf)"]),
    "not_a_param": ("""
        from ftclab import controller
        @controller("bad_param2", params={"k": 1.0})
        def bad_param2(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
            pass
        """, ["parameter 'k' must be a Param(...), got float"]),
    "state_signal_outside": ("""
        from ftclab import controller
        @controller("bad_size", state_size="n", state_signals={"x": (0, "2n")})
        def bad_size(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
            pass
        """, ["controller 'bad_size'", "state signal 'x' [0, 2) lies outside z (1,)"]),
    "signal_name": ("""
        from ftclab import controller
        @controller("bad_signal", signals={"ParseFromString": "n"})
        def bad_signal(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, out):
            pass
        """, ["signal name 'ParseFromString': use snake_case words"]),
    "signal_reserved": ("""
        from ftclab import controller
        @controller("bad_energy", signals={"tau_energy": "n"})
        def bad_energy(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, out):
            pass
        """, ["signal name 'tau_energy' is used twice or is one ftclab logs itself"]),
    # Before: SystemExit ended the command with the plugin's exit code (3) and no message at all.
    "system_exit": ("import sys\nsys.exit(3)\n",
                    ["fails to import (line 2): SystemExit(3): a plugin may not exit the command"]),
    "base_exception": ("class Boom(BaseException):\n    pass\nraise Boom('not an Exception')\n",
                       ["fails to import (line 3): Boom: not an Exception"]),
    # Before: the second definition silently replaced the first.
    "registered_twice": ("""
        from ftclab import controller
        @controller("twice")
        def first(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
            pass
        @controller("twice")
        def second(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
            pass
        """, ["controller 'twice' (second): the name is registered twice in this file (first by first, line 3; "
              "again at line 6)"]),
    "registered_twice_in_a_loop": ("""
        from ftclab import Param, controller
        for k in (1.0, 2.0):
            @controller("looped", params={"k": Param(k)})
            def looped(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
                pass
        """, ["controller 'looped' (looped): the name is registered twice in this file (first by looped, line 4; "
              "again at line 4)"]),
    "name_taken": ("""
        from ftclab import controller
        @controller("inftsmc")
        def mine(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
            pass
        """, ["controller 'inftsmc' (mine): the name is taken (already built in)"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_plugin_is_one_line_naming_the_file_and_writes_nothing(tmp_path: Path, case: str) -> None:
    text, parts = BAD[case]
    plugin = tmp_path / f"{case}.py"
    plugin.write_text(textwrap.dedent(text), encoding="utf-8")
    p = _cli("run", EXAMPLE_TOML, "--plugin", plugin, "--runs-dir", tmp_path / "runs", cwd=tmp_path)
    single_error(p.returncode, p.stderr, str(plugin), *parts)
    assert "Traceback" not in p.stderr and not (tmp_path / "runs").exists()


def test_what_a_plugin_prints_while_imported_does_not_break_json_output(tmp_path: Path) -> None:
    plugin = tmp_path / "chatty.py"
    plugin.write_text(EXAMPLE.read_text() + "\nprint('loaded my laws')\n", encoding="utf-8")
    p = _cli("controllers", "--plugin", plugin, "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "ismc" in json.loads(p.stdout)  # before: "loaded my laws" came first and the JSON did not parse
    assert "loaded my laws" in p.stderr


def test_a_ctrl_c_while_a_plugin_imports_is_an_interrupt_not_a_plugin_error(tmp_path: Path) -> None:
    # KeyboardInterrupt is the user's (Ctrl-C before the command installed its handlers): exit 130.
    plugin = tmp_path / "slow.py"
    plugin.write_text("raise KeyboardInterrupt\n", encoding="utf-8")
    p = _cli("run", EXAMPLE_TOML, "--plugin", plugin, "--runs-dir", tmp_path / "runs", cwd=tmp_path)
    assert p.returncode == 130 and "Traceback" not in p.stderr and "error" not in p.stderr, p.stderr
    assert not (tmp_path / "runs").exists()


def test_a_law_numba_cannot_compile_fails_before_the_run_is_created(tmp_path: Path) -> None:
    plugin = tmp_path / "untyped.py"
    plugin.write_text(textwrap.dedent("""
        from ftclab import controller

        def helper(x):  # not jitted: nopython code cannot call it
            return x

        @controller("untyped")
        def untyped(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
            for i in range(q.shape[0]):
                u[i] = helper(q[i])
        """), encoding="utf-8")
    scenario = tmp_path / "s.toml"
    scenario.write_text(EXAMPLE_TOML.read_text().replace("[controllers.ismc]", "[controllers.untyped]")
                        .replace("lam = [6.0, 4.0]\n", ""), encoding="utf-8")
    p = _cli("run", scenario, "--plugin", plugin, "--runs-dir", tmp_path / "runs", "-q", cwd=tmp_path)
    line = single_error(p.returncode, p.stderr, str(plugin), "controller 'untyped' (untyped)",
                        "does not compile in numba's nopython mode", "helper")
    assert len(line) < 500 and not (tmp_path / "runs").exists()


def test_the_plugin_file_itself_must_be_usable(tmp_path: Path, cli) -> None:
    for arg, part in ((tmp_path / "missing.py", "no such file"), (tmp_path, "not a regular file"),
                      (EXAMPLE_TOML, "a plugin is a Python file (.py)")):
        p = cli("validate", EXAMPLE_TOML, "--plugin", arg)  # refused before anything is imported: in this process
        single_error(p.code, p.err, str(arg), part)


def test_an_unknown_type_says_how_to_load_a_plugin(tmp_path: Path) -> None:
    p = _cli("run", EXAMPLE_TOML, "--runs-dir", tmp_path / "runs", cwd=tmp_path)
    single_error(p.returncode, p.stderr, "examples/ismc.toml", "controllers.ismc", "unknown controller 'ismc'",
                 "known: ", "computed_torque, ", "--plugin FILE.py", "ftclab.controllers")
    assert not (tmp_path / "runs").exists()


def test_a_failed_import_registers_nothing(tmp_path: Path) -> None:
    plugin = tmp_path / "half.py"
    plugin.write_text(textwrap.dedent("""
        from ftclab import controller
        @controller("half_first")
        def half_first(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
            pass
        raise ValueError("after the first law")
        """), encoding="utf-8")
    with pytest.raises(PluginError, match="fails to import"):
        ftclab.load_plugin(plugin)
    from ftclab.sim.registry import laws

    assert "half_first" not in laws()


# ----------------------------------------------------------------------------- installed plugins


def _dist(site: Path, module: str, body: str) -> None:
    info = site / "ftclab_test_plugin-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: ftclab-test-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[ftclab.controllers]\nmine = {module}\n")
    (site / f"{module}.py").write_text(textwrap.dedent(body), encoding="utf-8")


def test_an_installed_package_provides_laws_by_entry_point(tmp_path: Path) -> None:
    site = tmp_path / "site"
    _dist(site, "ep_laws", """
        from ftclab import Param, controller
        @controller("ep_zero", params={"k": Param(1.0, ge=0.0)})
        def ep_zero(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
            for i in range(q.shape[0]):
                u[i] = 0.0
        """)
    env = {"PYTHONPATH": f"{ROOT / 'src'}{os.pathsep}{site}"}
    p = _cli("controllers", "--json", cwd=tmp_path, env=env)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["ep_zero"]["source"] == str((site / "ep_laws.py").resolve())
    scenario = tmp_path / "s.toml"
    scenario.write_text(EXAMPLE_TOML.read_text().replace("[controllers.ismc]", "[controllers.ep_zero]")
                        .replace("lam = [6.0, 4.0]\n", ""), encoding="utf-8")
    p = _cli("validate", scenario, cwd=tmp_path, env=env)
    assert p.returncode == 0, p.stderr


def test_a_broken_installed_plugin_is_named(tmp_path: Path) -> None:
    site = tmp_path / "site"
    _dist(site, "ep_broken", "import not_a_module_anywhere\n")
    p = _cli("validate", EXAMPLE_TOML, cwd=tmp_path,
             env={"PYTHONPATH": f"{ROOT / 'src'}{os.pathsep}{site}"})
    single_error(p.returncode, p.stderr, "entry point 'mine' (ep_broken, package ftclab-test-plugin)",
                 "fails to import: ModuleNotFoundError")


# ----------------------------------------------------------------------------- sweeps ship the code


SWEEP = """
[sweep]
name = "ismc_k"
base = "{base}"
log = "metrics"
metrics = ["rmse", "peak_u"]

[grid]
"controllers.ismc.K" = [10.0, 30.0]
"sim.duration" = [0.3]
"""


def test_dask_workers_load_the_plugin_they_are_sent(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # The cluster's worker processes start without the plugin; the campaign ships its text.
    distributed = pytest.importorskip("distributed", reason="dask[distributed] is not installed")
    from ftclab.cli.root import main

    sweep = tmp_path / "ismc_k.toml"
    sweep.write_text(SWEEP.format(base=EXAMPLE_TOML.as_posix()), encoding="utf-8")
    results = {}
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        for where, extra in (("local", ["--workers", "1"]), ("dask", ["--scheduler", cluster.scheduler_address])):
            capsys.readouterr()
            code = main(["sweep", str(sweep), "--plugin", str(EXAMPLE), "--runs-dir", str(tmp_path / where),
                         "--json", "-q", *extra])
            out, err = capsys.readouterr()
            assert code == 0, err
            res = json.loads(out)
            assert res["status"] == "complete" and res["executed"] == 2, res
            results[where] = (Path(res["dir"]) / "points.jsonl").read_text()

    def metrics(text: str) -> list:
        rows = [json.loads(x) for x in text.splitlines() if x.strip()]
        return sorted((r["point"], json.dumps({c: {k: v for k, v in m.items() if k != "wall_time"}
                                                for c, m in r["metrics"].items()}, sort_keys=True))
                      for r in rows if "metrics" in r)

    assert metrics(results["local"]) == metrics(results["dask"]) and len(metrics(results["dask"])) == 2


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(f.relative_to(folder)): f.read_bytes() for f in sorted(folder.rglob("*")) if f.is_file()}


def test_a_campaign_refuses_to_resume_once_its_plugin_changed(tmp_path: Path) -> None:
    # Before: --resume ran the points not done with the edited law and kept the others' results from
    # the old one, in one table, silently.
    plugin = tmp_path / "ismc.py"
    plugin.write_text(EXAMPLE.read_text(), encoding="utf-8")
    sweep = tmp_path / "ismc_k.toml"
    sweep.write_text(SWEEP.format(base=EXAMPLE_TOML.as_posix()).replace("[0.3]", "[0.1]")
                     .replace('log = "metrics"', 'log = "metrics"\nonly = ["ismc"]'), encoding="utf-8")
    runs = tmp_path / "runs"
    p = _cli("sweep", sweep, "--plugin", plugin, "--runs-dir", runs, "--workers", "1", "--json", "-q", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    cdir = Path(json.loads(p.stdout)["dir"])
    manifest = json.loads((cdir / "campaign.json").read_text())
    assert manifest["plugins"]["ismc"]["sha256"] == hashlib.sha256(plugin.read_bytes()).hexdigest()
    before = _tree(cdir)
    plugin.write_text(EXAMPLE.read_text().replace("u[i] = acc", "u[i] = 1.001 * acc"), encoding="utf-8")  # another law
    p = _cli("sweep", sweep, "--plugin", plugin, "--runs-dir", runs, "--resume", cdir.name, "-q", cwd=tmp_path)
    single_error(p.returncode, p.stderr, str(plugin.resolve()), "controller 'ismc': the file changed since the "
                 "campaign started", f"resuming campaign {cdir.name} would mix its results")
    assert _tree(cdir) == before  # nothing written, no point run


def test_the_testing_example_of_the_docs_runs(tmp_path: Path) -> None:
    text = (ROOT / "docs" / "controllers.md").read_text(encoding="utf-8")
    block = text.split("## Testing a law", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]
    assert "run_scenario" in block and "assert" in block
    code = block.replace('"/tmp/runs"', repr(str(tmp_path / "runs")))
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT / "src")}, timeout=300)
    assert p.returncode == 0, p.stderr
    assert len(list((tmp_path / "runs").iterdir())) >= 1


def test_compare_tells_runs_made_with_different_plugin_code_apart(tmp_path: Path) -> None:
    edited = tmp_path / "ismc.py"
    edited.write_text(EXAMPLE.read_text().replace("Param(30.0,", "Param(31.0,"), encoding="utf-8")
    runs = tmp_path / "runs"
    ids = []
    for plugin in (EXAMPLE, edited):
        p = _cli("run", EXAMPLE_TOML, "--plugin", plugin, "--set", "sim.duration=0.2", "--runs-dir", runs,
                 "--json", "-q", cwd=tmp_path)
        assert p.returncode == 0, p.stderr
        ids.append(json.loads(p.stdout)["run_id"])
    p = _cli("compare", *ids, "--runs-dir", runs, "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    diff = json.loads(p.stdout)["scenario_diff"]
    shas = [hashlib.sha256(f.read_bytes()).hexdigest()[:12] for f in (EXAMPLE, edited)]
    assert diff["plugins.ismc"] == shas
    assert diff["controllers.ismc.K"] == [30.0, 31.0]  # the resolved default moved with the code


def test_loading_a_plugin_writes_no_bytecode_beside_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The file may be a stored run's copy (rerun loads it from the run's plugins/), and nothing writes into a
    stored run: with bytecode writing on (Python's default), its import leaves no __pycache__ there, nor beside a
    module of its own it imports; the setting is Python's again afterwards."""
    monkeypatch.setattr(sys, "dont_write_bytecode", False)
    monkeypatch.syspath_prepend(str(tmp_path))
    (tmp_path / "pyc_helper_gain.py").write_text("KP = 80.0\n", encoding="utf-8")
    plugin = tmp_path / "pyc_law.py"
    plugin.write_text(textwrap.dedent('''
        from ftclab import Param, controller
        from pyc_helper_gain import KP


        @controller("pyc_free_pd", params={"kp": Param(KP, "1/s²", "proportional gain", "", gt=0.0)},
                    doc="PD on the tracking error, for the bytecode check.")
        def pyc_free_pd(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
            for i in range(q.shape[0]):
                u[i] = -p[0] * (q[i] - qr[i]) - 15.0 * (qd[i] - qdr[i])
        '''), encoding="utf-8")
    assert ftclab.load_plugin(plugin) == ("pyc_free_pd",)
    assert not (tmp_path / "__pycache__").exists()
    assert sys.dont_write_bytecode is False
