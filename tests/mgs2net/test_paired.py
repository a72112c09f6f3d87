"""benchmarks/cvgl_paired.py: discordant counts and the exact McNemar test, checked by hand."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_spec = importlib.util.spec_from_file_location(
    "cvgl_paired", Path(__file__).resolve().parents[2] / "benchmarks" / "cvgl_paired.py")
paired = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(paired)


def test_mcnemar_exact_by_hand():
    # no discordant pair: nothing to test
    assert paired.mcnemar_exact(0, 0) == 1.0
    # 5 discordant, all one way: 2 · (1/2)^5
    assert paired.mcnemar_exact(0, 5) == pytest.approx(0.0625)
    assert paired.mcnemar_exact(5, 0) == pytest.approx(0.0625)
    # 1 vs 9: 2 · (C(10,0) + C(10,1)) / 2^10 = 22 / 1024
    assert paired.mcnemar_exact(1, 9) == pytest.approx(22 / 1024)
    # balanced: the two tails overlap, capped at 1
    assert paired.mcnemar_exact(3, 3) == 1.0
    # 4 vs 6: 2 · (1 + 10 + 45 + 120 + 210) / 1024 = 772 / 1024
    assert paired.mcnemar_exact(4, 6) == pytest.approx(772 / 1024)
    with pytest.raises(ValueError, match="b=-1"):
        paired.mcnemar_exact(-1, 2)


def test_paired_counts_and_compare_per_altitude():
    base = np.array([1, 1, 0, 0, 1, 0], bool)
    cand = np.array([1, 0, 1, 1, 1, 0], bool)
    r = paired.paired_counts(base, cand)
    assert r == {"queries": 6, "baseline": 3, "candidate": 4, "only_baseline": 1, "only_candidate": 2,
                 "mcnemar_p": pytest.approx(1.0)}
    alt = np.array([150, 150, 150, 200, 200, 200])
    res = [{o: base for o in paired.OUTCOMES} | {"altitude": alt},
           {o: cand for o in paired.OUTCOMES} | {"altitude": alt}]
    table = paired.compare(res, ["a", "b"])["b"]
    # 150 m: queries 0-2 — base hits 0, 1; candidate hits 0, 2
    assert table["150m"]["strict1"]["only_baseline"] == 1 and table["150m"]["strict1"]["only_candidate"] == 1
    # 200 m: queries 3-5 — only the candidate hits query 3
    assert table["200m"]["lenient1"]["baseline"] == 1 and table["200m"]["lenient1"]["candidate"] == 2
    assert table["all"]["prior_lenient1"]["queries"] == 6
    with pytest.raises(ValueError, match="shape"):
        paired.paired_counts(base, cand[:5])
    with pytest.raises(ValueError, match="not the baseline's queries"):
        paired.compare([res[0], res[1] | {"altitude": alt[::-1]}], ["a", "b"])
