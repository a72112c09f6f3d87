"""Per-query rankings of the retrieval evaluation and the CMC plot, against orders written down by hand.

Found by mutation testing (``benchmarks/mutation.py --modules mgs2net/evaluate.py``):
``rankings`` and ``evaluate_split(..., ranking_k=…)`` were reached by no test.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from .test_aggregation_and_evaluation import _MeanColour, _write_three_class_split


def _item(name, cid):
    from mgs2net.data.common import ViewItem

    return ViewItem(Path(f"/data/{cid}/{name}.png"), cid, 0)


def test_rankings_list_the_top_k_classes_best_first_with_ties_in_gallery_order():
    """Gallery = the identity basis, so a query's similarities are its own entries.
    q0 = (0.2, 0.9, 0.1, 0.9): g1 and g3 tie at 0.9 and keep gallery order (B, B), then A 0.2.
    q1 = (0.5, 0.1, 0.7, 0.3): C 0.7, A 0.5, B 0.3, B 0.1 — k = 10 is cut to the 4 items."""
    from mgs2net.evaluate import rankings

    gallery = [_item("g0", "A"), _item("g1", "B"), _item("g2", "C"), _item("g3", "B")]
    queries = [_item("q0", "A"), _item("q1", "B")]
    q = torch.tensor([[0.2, 0.9, 0.1, 0.9], [0.5, 0.1, 0.7, 0.3]], dtype=torch.float64)
    top3 = rankings(q, queries, torch.eye(4), gallery, k=3)
    assert top3[0] == {"query": "/data/A/q0.png", "class_id": "A", "top_class_ids": ["B", "B", "A"],
                       "top_similarities": [0.9, 0.9, 0.2]}
    assert top3[1]["top_class_ids"] == ["C", "A", "B"] and top3[1]["top_similarities"] == [0.7, 0.5, 0.3]
    all4 = rankings(q, queries, torch.eye(4), gallery, k=10)
    assert all4[1]["top_class_ids"] == ["C", "A", "B", "B"] and all4[1]["top_similarities"] == [0.7, 0.5, 0.3, 0.1]
    assert all4[1]["query"] == "/data/B/q1.png" and all4[1]["class_id"] == "B"


def test_rankings_keep_gallery_order_among_equal_items_of_different_classes_and_round_to_6_digits():
    """40 identical gallery descriptors of 40 classes: the top 3 are the first 3 in gallery order;
    the cosine 1/3 is reported as 0.333333."""
    from mgs2net.evaluate import rankings

    gallery = [_item(f"g{i}", f"c{i:02d}") for i in range(40)]
    out = rankings(torch.ones(1, 9) / 3.0, [_item("q", "c07")], torch.ones(40, 9) / 9.0, gallery, k=3)
    assert out[0]["top_class_ids"] == ["c00", "c01", "c02"]
    assert out[0]["top_similarities"] == [0.333333] * 3


def test_evaluate_split_rankings_follow_each_directions_own_queries_and_gallery(tmp_path):
    """The colour buildings of test_aggregation_and_evaluation: B's pure-green drone view finds C's
    green tile first (identical colour: cosine 1); C's green satellite query finds B's identical
    green drone view first. Each direction ranks its own gallery (drone→satellite: 3 tiles;
    satellite→drone: 4 drone views)."""
    from mgs2net.data.university1652 import read_retrieval_split
    from mgs2net.evaluate import evaluate_split

    _write_three_class_split(tmp_path)
    split = read_retrieval_split(tmp_path)
    plain = evaluate_split(_MeanColour(), split, 16, None)
    assert all("CMC" not in plain[d] and "rankings" not in plain[d] for d in ("drone_to_satellite", "satellite_to_drone"))
    result = evaluate_split(_MeanColour(), split, 16, None, cmc_up_to=4, ranking_k=5)
    # CMC: R@1 first (3/4, 2/3, as in test_aggregation_and_evaluation), every true match found by the
    # gallery's size (3 tiles; 4 drone views), cut to the gallery (3 entries for drone→satellite)
    d2s_cmc, s2d_cmc = result["drone_to_satellite"]["CMC"], result["satellite_to_drone"]["CMC"]
    assert len(d2s_cmc) == 3 and d2s_cmc[0] == pytest.approx(3 / 4) and d2s_cmc[2] == 1.0
    assert len(s2d_cmc) == 4 and s2d_cmc[0] == pytest.approx(2 / 3) and s2d_cmc[3] == 1.0
    d2s = {(r["class_id"], Path(r["query"]).name): r for r in result["drone_to_satellite"]["rankings"]}
    s2d = {r["class_id"]: r for r in result["satellite_to_drone"]["rankings"]}
    assert len(d2s) == 4 and len(s2d) == 3
    assert Path(d2s[("B", "1.png")]["query"]).parent.parent.name == "query_drone"
    assert d2s[("B", "1.png")]["top_class_ids"][0] == "C"
    assert d2s[("B", "1.png")]["top_similarities"][0] == pytest.approx(1.0, abs=1e-6)
    assert all(len(r["top_class_ids"]) == 3 for r in d2s.values())  # k = 5 cut to the 3 tiles
    assert s2d["C"]["top_class_ids"][0] == "B" and s2d["C"]["top_similarities"][0] == pytest.approx(1.0, abs=1e-6)
    assert sorted(s2d["C"]["top_class_ids"]) == ["A", "B", "B", "C"]  # the 4 drone views
    assert Path(s2d["A"]["query"]).parent.parent.name == "query_satellite"
    assert d2s[("A", "0.png")]["top_class_ids"][0] == "A" and s2d["A"]["top_class_ids"][0] == "A"


def test_cmc_plot_is_written_at_6_by_3_5_inches_and_120_dpi(tmp_path):
    from PIL import Image

    from mgs2net.evaluate import plot_cmc

    results = {"run": {"drone_to_satellite": {"CMC": [0.5, 0.75, 1.0]}, "satellite_to_drone": {"CMC": [0.25, 0.5, 1.0]}}}
    plot_cmc(results, tmp_path / "cmc.png", title="t")
    with Image.open(tmp_path / "cmc.png") as img:
        assert img.size == (720, 420)


# ----------------------------------------------------------------------------- retrieval_metrics details

def test_recall_at_one_percent_is_the_cmc_at_index_round_of_1_percent_of_the_gallery():
    """G = 200: index round(2.0) = 2, so a truth at 0-based rank 3 is not within it (R@1% = 0) and
    one at rank 2 is; over these two queries R@1% = 1/2. G = 1: index round(0.01) = 0 and the only
    item is the truth: R@1% = 1."""
    from mgs2net.evaluate import retrieval_metrics

    gallery = torch.eye(200)
    scores = torch.linspace(1.0, 0.0, 200)
    labels = torch.arange(200) + 1000
    labels[3], labels[2] = 0, 1  # query 0's truth at rank 3, query 1's at rank 2
    m = retrieval_metrics(torch.stack([scores, scores]), torch.tensor([0, 1]), gallery, labels, ks=(1,))
    assert m["R@1%"] == 0.5 and m["R@1"] == 0.0
    one = retrieval_metrics(torch.ones(1, 3), torch.tensor([7]), torch.ones(1, 3) / 3**0.5, torch.tensor([7]), ks=(1,))
    assert (one["R@1"], one["R@1%"], one["AP"]) == (1.0, 1.0, 1.0)


def test_ties_keep_gallery_order_so_a_late_truth_ranks_behind_every_equal_item():
    """50 identical gallery descriptors, the truth at index 30: rank 30, so R@10 = 0 and, with one
    true match, AP = (p_old + p)/2 = (0/30 + 1/31)/2 = 1/62 (the reference's trapezoid)."""
    from mgs2net.evaluate import retrieval_metrics

    gallery = torch.ones(50, 4) / 2.0
    labels = torch.arange(50) + 100
    labels[30] = 5
    m = retrieval_metrics(torch.ones(1, 4) / 2.0, torch.tensor([5]), gallery, labels, ks=(1, 10), cmc_up_to=32)
    assert m["R@10"] == 0.0 and m["AP"] == pytest.approx(1.0 / 62.0, abs=1e-12)
    assert m["CMC"][29] == 0.0 and m["CMC"][30] == 1.0


def test_cmc_accumulates_over_query_chunks():
    """The three queries of test_evaluate's CMC case (first true match at ranks 0, 1, 0), one per
    chunk: CMC = (2/3, 1, 1) as in a single pass."""
    from mgs2net.evaluate import retrieval_metrics

    gallery = torch.eye(3)
    q = torch.tensor([[0.9, 0.5, 0.1], [0.5, 0.9, 0.1], [0.1, 0.5, 0.9]])
    m = retrieval_metrics(q, torch.tensor([0, 0, 1]), gallery, torch.tensor([0, 2, 1]), ks=(1,), cmc_up_to=3, chunk=1)
    assert m["CMC"] == pytest.approx([2 / 3, 1.0, 1.0])
