"""`tram bench ci` end to end on the tiny rendered scenes (the CI suite)."""

import json

import numpy as np
import pytest

from conftest import shared_data
from tram_engine.bench import StageTimer, format_table, run_suite


@pytest.fixture(scope="module")
def ci_rows():
    shared_data("human_motion", "amass_sample_human_body_prior", "amass_sample.npz")
    return run_suite("ci", stages=("camera", "pipeline"), baseline=True, log=lambda m: None)


def test_ci_suite_measures_every_stage(ci_rows):
    by = {(r["scene"], r["stage"]): r for r in ci_rows}
    walk = by[("tiny-walk", "camera:masked")]
    assert not walk["static"] and walk["registered"] == 1.0
    assert 0 <= walk["ate_m"] < 0.5 and np.isfinite(walk["ate_s_m"])
    assert ("tiny-walk", "camera:unmasked") in by            # the --baseline run
    assert by[("tiny-static", "camera:masked")]["static"]    # a static preset is detected as static
    pipe = by[("tiny-walk", "pipeline")]
    assert pipe["detected"] >= 0.9
    for key in ("w_mpjpe100_mm", "wa_mpjpe100_mm", "rte_pct", "jitter_km_s3", "foot_sliding_mm"):
        assert np.isfinite(pipe[key]) and pipe[key] >= 0, key
    assert pipe["wa_mpjpe100_mm"] <= pipe["w_mpjpe100_mm"] + 1e-6   # aligning on all frames can only help
    assert {"t_people_s", "t_camera_s"} <= set(pipe)
    assert by[("tum-golden", "eval-traj (DynaSLAM vs GT)")]["ate_m"] == pytest.approx(0.016314, abs=5e-7)


def test_table_and_json(ci_rows, capsys):
    table = format_table(ci_rows)
    header = table.splitlines()[0].split()
    assert header[:2] == ["scene", "stage"] and "w_mpjpe100_mm" in header
    assert "time per stage (tiny-walk)" in table and "peak memory" in table
    from tram_engine.bench import to_json

    assert json.loads(to_json(ci_rows))[0]["scene"] == "tiny-walk"


def test_stage_timer_spans():
    timer = StageTimer()
    timer.progress("camera", 0, 10)
    timer.progress("people", 1, 10)
    timer.progress("camera:read", 5, 10)
    assert set(timer.spans) == {"camera", "people"}
    assert timer.spans["camera"][1] >= timer.spans["camera"][0]


def test_masking_summary_over_seeds():
    from tram_engine.bench import masking_summary

    ates = {"camera:masked": [0.002, 0.001, 0.004], "camera:unmasked": [0.002, 0.175, 0.002],
            "camera:masked-incremental": [0.4, 0.002, 0.003]}
    rows = [{"scene": f"w{i}", "preset": "walk-along", "stage": stage, "ate_m": a[i]}
            for stage, a in ates.items() for i in range(3)]
    rows.append({"scene": "static", "preset": "static", "stage": "camera:masked", "ate_m": None})
    median, mean, inc_median, inc_mean = masking_summary(rows)
    assert median["scene"] == "walk-along (3 seeds)" and median["stage"] == "camera median: masked vs unmasked"
    assert median["ate_m"] == pytest.approx(0.002) and median["baseline_over_masked"] == pytest.approx(1.0)
    assert mean["baseline_over_masked"] == pytest.approx((0.179 / 3) / (0.007 / 3))
    assert inc_median["stage"] == "camera median: masked vs incremental mapper"
    assert inc_median["baseline_over_masked"] == pytest.approx(1.5)
    assert inc_mean["ate_baseline_m"] == pytest.approx(0.405 / 3)
    assert masking_summary(rows[:1] + rows[3:4]) == []              # one seed: no summary


def test_paper_rows_run_droid_from_the_models_folder(tmp_path):
    """`tram bench --backend paper` on the tiny static scene, with DROID weights whose flow head
    predicts no motion (random otherwise): the static test must fire and the row is labelled."""
    import torch

    from tram_engine.bench import SUITES, PaperModels, _scene, bench_paper_camera
    from tram_engine.camera.droid.net import DroidNet

    shared_data("human_motion", "amass_sample_human_body_prior", "amass_sample.npz")
    torch.manual_seed(0)
    net = DroidNet()
    with torch.no_grad():
        net.update.delta[2].weight.zero_()
        net.update.delta[2].bias.zero_()
    torch.save({f"module.{k}": v for k, v in net.state_dict().items()}, tmp_path / "droid.pth")
    with pytest.raises(ValueError, match="no_such_folder"):
        bench_paper_camera(_scene(SUITES["ci"][1]), PaperModels(str(tmp_path / "no_such_folder"), device="cpu"))
    rows = bench_paper_camera(_scene(SUITES["ci"][1]), PaperModels(str(tmp_path), device="cpu"))
    assert rows[0]["stage"] == "camera:paper" and rows[0]["static"] and rows[0]["frames"] == 48


def test_camera_rows_of_a_panning_camera(monkeypatch):
    """The rotation-dominant path makes no SfM focal trials: the bench row says so instead of
    failing (`tram bench default` stopped at its pan scene and printed nothing)."""
    from tram_engine.bench import Scene, _scene, bench_camera
    from tram_engine.camera import lite

    shared_data("human_motion", "amass_sample_human_body_prior", "amass_sample.npz")
    gt = _scene(Scene("tiny-pan", "pan", 48, 320, 180))
    searched = []
    real_estimate = lite.estimate

    def estimate(*args, **kwargs):
        est = real_estimate(*args, **kwargs)
        searched.append((kwargs.get("intrinsics") is None, est.stats.get("motion_class")))
        return est

    monkeypatch.setattr(lite, "estimate", estimate)
    rows = {r["stage"]: r for r in bench_camera(gt, baseline=False)}
    assert searched == [(False, "rotation"), (True, "rotation")]     # known intrinsics, then the search
    row = rows["camera:focal-search"]
    assert row["motion"] == "rotation" and row["focal_maps"] == 0 and row["focal_error_pct"] < 5
    assert rows["camera:masked"]["motion"] == "rotation"
