"""Mutation testing of the numeric core with mutmut, within a time budget; prints JSON.

For each module (a file or a package folder) the tracked working tree is copied to a
temporary folder, mutmut is configured there (``setup.cfg``: ``only_mutate`` = the module,
the module's tests as the test selection) and ``mutmut run`` is given the module's share of
the budget; whatever it decided by then is read back from its result files (mutmut saves
each verdict as it comes, so a run cut by the budget still counts what it checked).

Per module: ``mutants`` (generated), ``killed`` (a selected test failed, incl. timeouts),
``survived`` (every selected test passed, or no selected test reaches the mutated function:
``no_tests`` of them), ``not_checked`` (the budget ran out first), ``mutation_score`` =
killed / (killed + survived), ``mutation_score_non_equivalent`` (the same without the
survivors this script recognises as equivalent, see :data:`EQUIVALENT`), and the survivors:
file:line, function, the mutated line and, when recognised, why it is equivalent.

Not part of CI (minutes to hours). Needs ``pip install -e .[mutation]`` (mutmut 3.10.0,
chosen over cosmic-ray 8.9.0 and pytest-gremlins 1.12.2 by measurement, see
docs/mutation.md). Examples::

    nice -n 15 python benchmarks/mutation.py --modules sim/world/georef.py --budget-s 900
    nice -n 15 python benchmarks/mutation.py --budget-s 14400 --max-children 2 --out mutation.json

Every run is deterministic for a given source tree: mutmut's mutants are enumerated; with
``--sample N`` (for the modules too slow to check whole, e.g. ``navfuse/estimators``) N of them
are drawn with ``random.Random(--sample-seed)`` and only those checked, the rest reported
``not_checked`` (the score is then an estimate over a uniform sample). A budget cut is not a
sample: mutmut checks the mutants with the fastest tests first. The speed reported is mutants
checked per second of wall time on this machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The numeric core (issue: "Tests that a plausible bug cannot pass") and the tests that aim at each part.
MODULES: dict[str, list[str]] = {
    "navfuse/mavlink/frames.py": ["tests/mavlink/test_frames.py", "tests/mavlink/test_stream_command.py", "-k", "frame"],
    "sim/world/georef.py": ["tests/sim_world/test_sources.py", "tests/regression/test_frame_directions.py",
                            "tests/regression/test_georef_contract.py"],
    "mgs2net/model/salad.py": ["tests/mgs2net/test_salad.py", "tests/regression/test_aggregation_and_evaluation.py",
                               "tests/regression/test_salad_contract.py"],
    "mgs2net/evaluate.py": ["tests/mgs2net/test_evaluate.py", "tests/regression/test_aggregation_and_evaluation.py",
                            "tests/regression/test_evaluation_rankings.py"],
    "sim/camera": ["tests/sim_world/test_camera.py", "tests/sim_world/test_ortho_effects.py",
                   "tests/regression/test_frame_directions.py", "tests/regression/test_newer_directions.py",
                   "tests/regression/test_camera_contract.py", "tests/regression/test_camera_geometry_contract.py"],
    "navfuse/aiding": ["tests/estimators/test_aiding.py", "tests/estimators/test_heading_floor.py",
                       "tests/estimators/test_ground_point.py", "tests/estimators_gtsam/test_factors.py",
                       "tests/estimators_gtsam/test_gating.py", "tests/regression/test_newer_directions.py",
                       "tests/regression/test_aiding_contract.py",
                       "-k", "not slow_30m_fix_bias and not wrong_roll_prior"],
    # the flights of ten minutes, the JSBSim replay and the wrong-roll-prior flights (30-140 s each here) are left
    # out: every mutant runs its tests; the rest (ground point, re-acquisition, bad input, lag) take ≤ 4 s each
    "navfuse/estimators": ["tests/estimators/test_eskf.py", "tests/estimators/test_imu_noise.py",
                           "tests/estimators_gtsam/test_factors.py", "tests/estimators_gtsam/test_tracking.py",
                           "tests/regression/test_earth_physics.py", "tests/regression/test_eskf_process_noise.py",
                           "tests/regression/test_estimator_contract.py", "tests/estimators/test_ground_point.py",
                           "tests/estimators/test_reacquisition.py", "tests/estimators_gtsam/test_reacquisition.py",
                           "tests/estimators_gtsam/test_bad_input.py", "tests/estimators_gtsam/test_lag.py",
                           "-k", "not ten_minutes and not jsbsim_flight and not slow_30m_fix_bias and not wrong_roll_prior"],
}

#: Survivors recognised as equivalent mutants: (regex on the mutated line, why no test can kill it[, the
#: function it is limited to]).
EQUIVALENT: list[tuple[str, ...]] = [
    (r"np\.asarray\([^()]*dtype=None\)|np\.asarray\(\w+, \)",
     "np.asarray without dtype=float: every caller's result goes through float arithmetic (+ 0.5, * gsd), "
     "so int and float inputs give the same numbers"),
    (r"np\.zeros_like\((None|np\.asarray\(None, dtype=float\))\)",
     "np.zeros_like(anything) is zero: the 0-d zero it makes of None broadcasts to the same 0 m heights"),
    (r"stamps\.open\(newline=None\)",
     "universal newlines differ from newline='' only for a line break inside a quoted CSV field, "
     "i.e. a frame file name containing a line break"),
    (r"if not rate or rate < 0:",
     "rate == 0 is the only value where '< 0' and '<= 0' differ, and 'not rate' already refuses it"),
    # navfuse/aiding
    (r"return np\.asarray\(p\[:2\], \)$",
     "fix_position_ne: GeoOrigin.to_ned already returns float64 (astype(float)), so the dtype changes nothing"),
    (r"np\.array\(innovation_ne\[:3\], dtype=float\)",
     "the reset rule reads a rejected fix's innovation per horizontal axis only (it.y[0], it.y[1]): a third "
     "(altitude) entry kept in it is never read"),
    (r"cov_ne=np\.asarray\(obs\.cov_ne_m2, \),",
     "the ground point's covariance is only scaled by a float inflation and added to float matrices: an integer "
     "matrix gives the same numbers"),
    # navfuse/estimators
    (r"x\[6\], x\[7\], x\[8\], x\[9\] = .*\w \/ inv",
     "the attitude update multiplies by the exact quaternion exponential, so |q| = 1 to rounding and inv = 1/|q| is "
     "1 ± 1e-16: dividing one component by it instead of multiplying changes q by that rounding"),
    (r'getattr\(self, "_t_imu", None\)',
     "_t_imu is set by initialize(), and _estimate_time raises RuntimeError before reading it when not initialised"),
    (r"\(r0(\d) \* wn - r1\1 \* we \+ r2\1 \* wd\)",
     "the Earth rate in the local NED frame has no east component (Ω cos φ, 0, −Ω sin φ): the sign of the term in "
     "we = 0 changes nothing"),
    (r"if wrap else y \+ bias\)",
     "the only additive-bias measurement that is not wrapped is the baro, and it carries no precomputed innovation "
     "(y is None), so the non-wrapped branch never runs"),
    (r"^w = 2\.0 / var",
     "scaling every weight of the weighted non-negative least-squares Allan fit by 2 leaves its solution unchanged"),
    (r"omega_b = np\.asarray\(sample\.omega_b, \)$",
     "ImuSample rates are float arrays (the IMU stream's dtype is float64), so the dtype changes nothing"),
    (r"^return \(1\.0, [\d.]+ \* rx, [\d.]+ \* ry, [\d.]+ \* rz\)$",
     "the small-angle branch of the quaternion exponential runs only for rotations below 1e-12 rad: a changed "
     "factor errs by less than 1e-12 rad per step, not observable in double precision over any flight "
     "(equivalent in practice, not in exact arithmetic)", "_quat_exp"),
    (r'float\("NAN"\)',
     "float() reads 'nan' in any case: float('NAN') is the same nan"),
    # sim/camera
    (r"^rel = \[0\.0, .*\]$|np\.clip\(\(dist - np\.sqrt\(3\.0\)\) \* cell_m",
     "the clearance maps only let the ray march skip space: other height levels or a more conservative clearance "
     "(√3 instead of √2 cells) give the same hits in more steps (tests/sim_world/test_camera.py checks the march against "
     "a brute-force one); the first level (the DSM minimum) is not covered by this", "_build_clearance"),
    (r"np\.asarray\(sky_rgb, None\)",
     "the sky colour is a tuple of floats (SKY_RGB), so np.asarray gives float64 without the dtype"),
    (r"^return False$",  # only in _numba_available (function-scoped: the third element)
     "_numba_available → False: the torch caster renders the same frame as the compiled one "
     "(tests/sim_world/test_camera.py::test_numba_and_torch_renderers_give_the_same_frame), only slower", "_numba_available"),
    (r"\.reshape\(-2(, 3)?\)",
     "numpy reads any negative size in reshape as 'the rest', like -1"),
    (r"torch\.where\(rx < \+1e-12, fx / \(-rx\)",
     "for |rx| < 1e-12 cells per unit t both branches give a step of at least 1e9 or fx·1e12, and the 1e-3/‖r‖ term "
     "adds ≥ 1e6: the ray leaves the window either way (rx ≥ 1e-12 takes the first branch unchanged)"),
    (r"valid = \(w >= 0\) & \(u >= -0\.5\)",
     "w == 0 (a ground point on the horizon line) gives u, v = ±inf or nan, which fail the bounds that follow"),
    # mgs2net/model/salad.py
    (r'einsum\("BLN,BMN->BLM"',
     "einsum subscripts are letters: upper case names the same axes"),
    (r"F\.normalize\(v, \)|F\.normalize\(t, (dim=\+1)?\)|dim=\+1\), dim=-1\)|, dim=\+1\)$|v\], dim=-1\), \)$",
     "on the 2-D [B, D] token and descriptor, dim=1 (F.normalize's default), dim=+1 and dim=-1 are the same axis; "
     "the cluster normalisation's default dim=1 is the ℓ axis it names"),
    (r"torch\.full\(\(batch, (m \+ 1|n)\), norm, dtype=like\.dtype, (device=None)?\)",
     "device of the marginals: every test and the product's CPU runs have like.device == cpu, the default"),
    (r"dustbin\.expand\(b, 1, n\)\.to\(None\)",
     "the dust bin is a parameter of the module whose convolutions make the scores, so it already has their dtype"),
    (r"^u = None$",
     "u is overwritten by the first Sinkhorn iteration before it is read (iterations ≥ 1: the product uses 3)"),
    # mgs2net/evaluate.py
    (r"torch\.zeros\((len\(cols\)|n_cmc \+ 1), (dtype=None)?\)|torch\.arange\(n_gallery, (dtype=None)?\)"
     r"|\.sum\(dim=0\)\.to\(None\)|\[: n_cmc \+ 1\]\.to\(None\)",
     "float32/int64 instead of float64 for hit counts and ranks: integers below 2^24 are exact in float32, and the "
     "divisions promote to float64"),
    (r"min\(round\(0\.01 \* n_gallery\), n_gallery \+ 1\)",
     "the clamp never binds for G ≥ 1 (round(0.01·G) ≤ G − 1), so raising it changes nothing"),
    (r"minlength=n_cmc \+ 2\)\[: n_cmc \+ 1\]|minlength=n_cmc \+ 1\)\[: n_cmc \+ 2\]",
     "bincount of values clamped to n_cmc has length n_cmc + 1 whatever minlength beyond that; the slice keeps n_cmc + 1"),
    (r"torch\.sort\(sim, descending=True, stable=True\)",
     "sort's default dim is -1, the gallery axis of the 2-D similarity"),
    (r"chunk: int = 257|batch_size: int = 33|progress: bool = True|workers: int = 1,",
     "batch size, query chunk, progress bar and loader workers change how the same numbers are computed, not them"),
    (r"image_size, source\), batch_size, (?:(?:None|progress), (?:None|name), workers|(?:progress|name), workers|progress, name, \))$",
     "compute_descriptors' progress flag and title only label the (disabled) progress bar; workers defaults to the 0 passed"),
]

#: mutmut's exit-code → status table (mutmut/stats.py), folded into the counts reported here.
KILLED = {"killed", "timeout", "caught by type check", "segfault"}
SURVIVED = {"survived", "no tests"}


def _copy_tree(dest: Path) -> None:
    """The working tree's tracked and untracked-but-not-ignored files (what a commit would hold)."""
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT, check=True,
                           capture_output=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def _setup_cfg(module: str, tests: list[str]) -> str:
    only = f"{module}/*" if not module.endswith(".py") else module
    lines = ["[mutmut]", "source_paths=", "    navfuse", "    sim", "    mgs2net", "only_mutate=", f"    {only}",
             "pytest_add_cli_args_test_selection="] + [f"    {t}" for t in tests]
    lines += ["pytest_add_cli_args=", "    -p", "    no:cacheprovider", "    -q"]
    return "\n".join(lines) + "\n"


def _mutant_names(work: Path, module: str) -> list[str]:
    """Every generated mutant of ``module`` (the keys of mutmut's ``.meta`` files), sorted."""
    prefix = module if module.endswith(".py") else module.rstrip("/") + "/"
    names = []
    for meta_path in sorted((work / "mutants").rglob("*.py.meta")):
        rel = meta_path.relative_to(work / "mutants").as_posix()[: -len(".meta")]
        if rel == module or rel.startswith(prefix):
            names += json.loads(meta_path.read_text())["exit_code_by_key"]
    return sorted(names)


def _run_mutmut(work: Path, budget_s: float, max_children: int, nice: int, names: list[str] | None = None,
                log_name: str = "mutmut.log") -> dict:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # the copy's mutants/ must win
    env.update(OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONDONTWRITEBYTECODE="1")
    cmd = ["nice", "-n", str(nice), sys.executable, "-m", "mutmut", "run", "--max-children", str(max_children)]
    cmd += list(names or [])
    start = time.monotonic()
    with open(work / log_name, "wb") as log:
        proc = subprocess.Popen(cmd, cwd=work, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            proc.wait(timeout=budget_s)
            finished = True
        except subprocess.TimeoutExpired:
            finished = False
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    return {"finished": finished, "returncode": proc.returncode, "wall_s": round(time.monotonic() - start, 1)}


def _results(work: Path, module: str) -> list[dict]:
    """Every mutant of ``module`` with its status and location, from mutmut's ``.meta`` files."""
    from mutmut.stats import status_by_exit_code

    rows = []
    prefix = module if module.endswith(".py") else module.rstrip("/") + "/"
    for meta_path in sorted((work / "mutants").rglob("*.py.meta")):
        rel = meta_path.relative_to(work / "mutants").as_posix()[: -len(".meta")]
        if not (rel == module or rel.startswith(prefix)):
            continue
        meta = json.loads(meta_path.read_text())
        source = (work / rel).read_text().splitlines()
        for key, code in meta["exit_code_by_key"].items():
            span = (meta.get("source_span_by_key") or {}).get(key)
            line = span[0] if span else None
            func = key.split("__mutmut_")[0].split(".")[-1].replace("ǁ", ".").lstrip("x.")
            rows.append({"mutant": key, "file": rel, "line": line, "function": func,
                         "status": status_by_exit_code[code],
                         "original": source[line - 1].strip() if line and line <= len(source) else None})
    return rows


def _mutated_lines(work: Path, rel: str, mutant: str, cache: dict) -> str | None:
    """The lines in which mutant ``mutant`` differs from the original function, read from the
    trampolined copy mutmut writes (``mutants/FILE``: ``NAME__mutmut_orig`` beside each ``NAME__mutmut_K``)."""
    import ast
    import difflib

    if rel not in cache:
        text = (work / "mutants" / rel).read_text()
        lines = text.splitlines()
        funcs = {}
        for node in ast.walk(ast.parse(text)):  # whole lines by line number: get_source_segment re-splits the text per call
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and "__mutmut_" in node.name:
                funcs[node.name] = "\n".join(lines[node.lineno - 1:node.end_lineno])
        cache[rel] = funcs
    funcs = cache[rel]
    name = mutant.rsplit(".", 1)[-1]
    orig = funcs.get(name.rsplit("__mutmut_", 1)[0] + "__mutmut_orig")
    mutated = funcs.get(name)
    if orig is None or mutated is None:
        return None
    orig_lines, mut_lines = orig.splitlines()[1:], mutated.splitlines()[1:]  # the def lines differ by name
    plus = [ln[1:].strip() for ln in difflib.unified_diff(orig_lines, mut_lines, lineterm="", n=0)
            if ln.startswith("+") and not ln.startswith("+++")]
    return " / ".join(plus) if plus else None


def _equivalent(mutated: str | None, function: str | None = None) -> str | None:
    for pattern, why, *only in EQUIVALENT:
        if only and (function or "").split(".")[-1].lstrip("_") != only[0].lstrip("_"):
            continue
        if mutated and re.search(pattern, mutated):
            return why
    return None


def _sampled_run(work: Path, module: str, budget_s: float, max_children: int, nice: int, sample: int,
                 seed: int) -> dict:
    """A uniform random sample of ``sample`` mutants (``random.Random(seed)``): a first mutmut run
    given a name no mutant has generates the mutants and collects which tests reach which
    function (it then stops: nothing matches), the second checks only the sampled names."""
    import random

    start = time.monotonic()
    probe = _run_mutmut(work, budget_s, max_children, nice, ["navfuse-no-such-mutant"], "mutmut_probe.log")
    names = _mutant_names(work, module)
    chosen = sorted(random.Random(seed).sample(names, min(sample, len(names))))
    left = budget_s - (time.monotonic() - start)
    run = _run_mutmut(work, left, max_children, nice, chosen) if chosen and left > 0 else \
        {"finished": False, "returncode": None, "wall_s": 0.0}
    run.update(sampled=len(chosen), sample_seed=seed, generation_wall_s=probe["wall_s"],
               wall_s=round(time.monotonic() - start, 1))
    return run


def mutate_module(module: str, tests: list[str], budget_s: float, max_children: int, nice: int,
                  show_diffs: int, keep: Path | None, reuse: Path | None = None, sample: int = 0,
                  sample_seed: int = 0) -> dict:
    """Mutate ``module`` in a fresh copy of the tree (or only read the results kept in ``reuse``);
    with ``sample`` > 0 only that many mutants drawn at random (the rest stay ``not_checked``)."""
    work = reuse if reuse is not None else Path(tempfile.mkdtemp(prefix="navfuse-mutation-"))
    try:
        if reuse is None:
            _copy_tree(work)
            (work / "setup.cfg").write_text(_setup_cfg(module, tests))
            if sample > 0:
                run = _sampled_run(work, module, budget_s, max_children, nice, sample, sample_seed)
            else:
                run = _run_mutmut(work, budget_s, max_children, nice)
        else:
            run = {"finished": None, "returncode": None, "wall_s": None, "reused": str(reuse)}
        rows = _results(work, module)
        survivors = [r for r in rows if r["status"] in SURVIVED]
        cache: dict = {}
        for r in survivors[:show_diffs]:
            r["mutated"] = _mutated_lines(work, r["file"], r["mutant"], cache)
            r["equivalent"] = _equivalent(r["mutated"], r["function"])
        killed = sum(r["status"] in KILLED for r in rows)
        survived = len(survivors)
        equivalent = sum(bool(r.get("equivalent")) for r in survivors)
        checked = killed + survived
        result = {
            "module": module, "tests": tests, **run,
            "mutants": len(rows), "killed": killed, "survived": survived,
            "no_tests": sum(r["status"] == "no tests" for r in rows),
            "timeout": sum(r["status"] == "timeout" for r in rows),
            "not_checked": sum(r["status"] == "not checked" for r in rows),
            "other": sum(r["status"] not in KILLED | SURVIVED | {"not checked"} for r in rows),
            "equivalent_survivors": equivalent,
            "mutation_score": round(killed / checked, 4) if checked else None,
            "mutation_score_non_equivalent": round(killed / (checked - equivalent), 4) if checked > equivalent else None,
            "mutants_checked_per_s": round(checked / run["wall_s"], 4) if run["wall_s"] else None,
            "survivors": [{k: r.get(k) for k in ("file", "line", "function", "status", "original", "mutated", "equivalent")}
                          for r in survivors],
        }
        if not rows or (run.get("finished") and not checked):  # e.g. the clean test run failed
            result["error"] = (work / "mutmut.log").read_text(errors="replace")[-2000:]
        return result
    finally:
        if keep is not None and reuse is None:
            shutil.copytree(work, keep / module.replace("/", "_"), dirs_exist_ok=True)
        if reuse is None:
            shutil.rmtree(work, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--modules", default=",".join(MODULES), help="comma-separated keys of MODULES (files or folders)")
    ap.add_argument("--budget-s", type=float, default=3600.0, help="total wall-time budget, s")
    ap.add_argument("--module-budget-s", type=float, default=None, help="cap per module, s (default: budget / modules)")
    ap.add_argument("--max-children", type=int, default=1, help="mutmut worker processes")
    ap.add_argument("--nice", type=int, default=15)
    ap.add_argument("--show-diffs", type=int, default=200, help="survivors per module whose mutated line is shown")
    ap.add_argument("--keep", type=Path, default=None, help="keep each module's mutmut folder under this folder")
    ap.add_argument("--reuse", type=Path, default=None,
                    help="only report the results kept in this folder (one module; from --keep or an interrupted run)")
    ap.add_argument("--sample", type=int, default=0,
                    help="check only this many mutants per module, drawn uniformly at random (0: all)")
    ap.add_argument("--sample-seed", type=int, default=0, help="seed of --sample's draw (random.Random)")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = ap.parse_args(argv)

    import mutmut

    modules = [m.strip() for m in args.modules.split(",") if m.strip()]
    unknown = [m for m in modules if m not in MODULES]
    if unknown:
        ap.error(f"--modules: unknown {unknown}; expected among {list(MODULES)}")
    if args.reuse is not None and len(modules) != 1:
        ap.error("--reuse reads one module's folder: give exactly one --modules")
    start = time.monotonic()
    report = {
        "tool": f"mutmut {mutmut.__version__}", "machine": f"{platform.node()} ({os.cpu_count()} CPUs)",
        "python": platform.python_version(), "budget_s": args.budget_s, "max_children": args.max_children,
        "seed": args.sample_seed if args.sample else None, "sample": args.sample or None, "deterministic": True,
        "modules": {}, "not_run": [],
    }
    for i, module in enumerate(modules):
        left = args.budget_s - (time.monotonic() - start)
        share = left / (len(modules) - i)
        budget = min(share, args.module_budget_s) if args.module_budget_s else share
        if budget < 30 and args.reuse is None:
            report["not_run"].append(module)
            continue
        report["modules"][module] = mutate_module(module, MODULES[module], budget, args.max_children, args.nice,
                                                  args.show_diffs, args.keep, args.reuse, args.sample,
                                                  args.sample_seed)
    report["wall_s"] = round(time.monotonic() - start, 1)
    text = json.dumps(report, indent=2, ensure_ascii=False)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
