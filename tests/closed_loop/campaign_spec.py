"""The small campaign the campaign tests run: 2 seeds × 2 fix σ, 15 s flights denied from 7 s."""

from __future__ import annotations

import json
from pathlib import Path

from navfuse.campaign import CampaignSpec

SPEC = CampaignSpec.model_validate({
    "name": "test-campaign",
    "study": {"gnss_denied": [[7.0, None]], "report": {"plots": False, "html": False},
              "fix_source": {"parametric": {"outlier_probability": 0.0, "dropouts": []}}},
    "overrides": {"duration_s": 15.0},
    "seeds": [1, 2],
    "grid": {"fix_source.parametric.sigma_m": [2.0, 8.0]},
})


def finished(out: Path) -> dict[str, float]:
    """run id → mtime of its metrics.json, for runs that completed."""
    done = {}
    for m in (out / "runs").glob("*/metrics.json"):
        if json.loads(m.read_text()).get("status") == "complete":
            done[m.parent.name] = m.stat().st_mtime_ns
    return done


def check_table(out: Path, result: dict) -> None:
    """4 rows, each equal to its run folder's metrics; σ 8 m fixes give a larger error than σ 2 m."""
    import pandas as pd

    table = pd.read_csv(out / "table.csv")
    assert len(table) == 4 and sorted(table["seed"]) == [1, 1, 2, 2]
    for _, row in table.iterrows():
        m = json.loads((out / "runs" / row["id"] / "metrics.json").read_text())
        assert row["fused_horizontal_rmse_m"] == m["fused"]["horizontal_rmse_m"]
        assert row["imu_only_horizontal_rmse_m"] == m["imu_only"]["horizontal_rmse_m"]
        assert m["duration_s"] == 15.0 and m["seed"] == row["seed"]
    # the Parquet table holds the same rows, column types kept (read by pyarrow itself, not pandas' CSV path)
    import pyarrow.parquet as pq

    parquet = pq.read_table(out / "table.parquet")
    assert parquet.num_rows == 4 and parquet.column_names == list(table.columns)
    assert parquet.schema.field("seed").type == "int64"
    pq_rows = {r["id"]: r for r in parquet.to_pylist()}
    for _, row in table.iterrows():
        assert pq_rows[row["id"]]["fused_horizontal_rmse_m"] == row["fused_horizontal_rmse_m"]
        assert pq_rows[row["id"]]["seed"] == row["seed"]
    by_sigma = table.groupby("fix_source.parametric.sigma_m")["fused_horizontal_rmse_m"].mean()
    assert by_sigma[8.0] > by_sigma[2.0]
    for name in ("errors.png", "drift_vs_distance.png", "failure_rate.png", "summary.json"):
        assert (out / name).stat().st_size > 0
    assert result["summary"]["finished_runs"] == 4
