"""Recall@K, Recall@1% and AP against hand-computed values (University-1652 reference rules)."""

from __future__ import annotations

import pytest
import torch

from mgs2net.evaluate import retrieval_metrics


def _ranked(scores: list[float]) -> torch.Tensor:
    """One query whose cosine with gallery item i is scores[i] (gallery = identity basis)."""
    return torch.tensor([scores])


def test_single_true_match_at_rank_two_with_distractors():
    # gallery: [true 0, distractor 7, distractor 8, other 1]; distractors rank above the truth
    gallery = torch.eye(4)
    g_labels = torch.tensor([0, 7, 8, 1])
    m = retrieval_metrics(_ranked([0.5, 0.9, 0.7, 0.1]), torch.tensor([0]), gallery, g_labels, ks=(1, 2, 3))
    assert m["R@1"] == 0.0 and m["R@2"] == 0.0 and m["R@3"] == 1.0
    assert m["AP"] == pytest.approx(1 / (2 * 3))  # one match at 0-based rank 2


def test_removing_distractors_changes_rank_and_ap():
    gallery = torch.eye(4)[[0, 3]]
    m = retrieval_metrics(_ranked([0.5, 0.0, 0.0, 0.1]), torch.tensor([0]), gallery, torch.tensor([0, 1]), ks=(1,))
    assert m["R@1"] == 1.0 and m["AP"] == 1.0


def test_two_true_matches_trapezoid_ap():
    # satellite→drone: two true drone views at ranks 0 and 2 → AP = ½(1+1)/2 + ½(½ + ⅔)/2
    gallery = torch.eye(4)
    m = retrieval_metrics(_ranked([0.9, 0.8, 0.7, 0.1]), torch.tensor([5]), gallery, torch.tensor([5, 6, 5, 6]), ks=(1,))
    assert m["AP"] == pytest.approx(0.5 + 0.5 * (0.5 + 2 / 3) / 2)
    assert m["R@1"] == 1.0


def test_junk_items_labelled_minus_one_are_removed_before_ranking():
    gallery = torch.eye(3)
    m = retrieval_metrics(_ranked([0.5, 0.9, 0.1]), torch.tensor([2]), gallery, torch.tensor([0, -1, 2]), ks=(1, 2))
    assert m["R@1"] == 0.0 and m["R@2"] == 1.0 and m["AP"] == pytest.approx(0.25)


def test_recall_at_one_percent_uses_reference_index():
    # 200 gallery items → CMC[round(2.0)] = hit within the top 3
    gallery = torch.eye(200)
    scores = torch.linspace(1.0, 0.0, 200)
    g_labels = torch.arange(200) + 1000
    g_labels[2] = 0  # truth at rank 2
    m = retrieval_metrics(scores.view(1, -1), torch.tensor([0]), gallery, g_labels, ks=(1, 2))
    assert (m["R@1"], m["R@2"], m["R@1%"]) == (0.0, 0.0, 1.0)


def test_query_without_match_counts_as_miss():
    gallery = torch.eye(2)
    q = torch.eye(2)
    m = retrieval_metrics(q, torch.tensor([0, 9]), gallery, torch.tensor([0, 1]), ks=(1,))
    assert m["R@1"] == 0.5 and m["AP"] == 0.5


def test_chunked_evaluation_equals_single_pass():
    g = torch.Generator().manual_seed(0)
    q = torch.nn.functional.normalize(torch.randn(37, 16, generator=g), dim=1)
    gal = torch.nn.functional.normalize(torch.randn(50, 16, generator=g), dim=1)
    ql, gl = torch.randint(0, 10, (37,), generator=g), torch.randint(0, 12, (50,), generator=g)
    chunked, single = retrieval_metrics(q, ql, gal, gl, chunk=4), retrieval_metrics(q, ql, gal, gl, chunk=1000)
    assert chunked == pytest.approx(single, abs=1e-12)


def test_cmc_curve_is_cumulative_first_hit_fraction():
    gallery = torch.eye(3)
    q = torch.tensor([[0.9, 0.5, 0.1], [0.5, 0.9, 0.1], [0.1, 0.5, 0.9]])
    # gallery labels [0, 2, 1]; first true match at ranks 0, 1 and 0
    m = retrieval_metrics(q, torch.tensor([0, 0, 1]), gallery, torch.tensor([0, 2, 1]), ks=(1,), cmc_up_to=3)
    assert m["CMC"] == pytest.approx([2 / 3, 1.0, 1.0])
    assert m["R@1"] == pytest.approx(2 / 3)
