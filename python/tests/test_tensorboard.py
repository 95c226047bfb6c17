"""`maca train` writes TensorBoard event files in tb/ with metrics.csv's numbers."""

import csv
import json

import numpy as np
import pytest


@pytest.fixture(scope="module")
def tb_run(run_maca, tmp_path_factory):
    """A short 2U1O run that validates often (10 episodes every 100 ms): many metrics rows."""
    out = tmp_path_factory.mktemp("tb") / "run"
    run_maca(
        "train", "--scenario", "2u1o", "--steps", "4000", "--batch", "64", "--envs", "8",
        "--eval-every", "100ms", "--eval-episodes", "10", "--test-episodes", "10", "--quiet",
        "--out", out,
    )
    return out


def _metrics(run):
    with open(run / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_tensorboard_scalars_equal_metrics_csv(tb_run):
    tbparse = pytest.importorskip("tbparse")
    files = sorted((tb_run / "tb").glob("events.out.tfevents.*"))
    assert len(files) == 1, files
    reader = tbparse.SummaryReader(str(tb_run / "tb"))
    scalars = reader.scalars
    rows = _metrics(tb_run)
    assert rows, "the run validated at least once"
    columns = list(rows[0].keys())
    metric_tags = set(scalars["tag"]) - {t for t in scalars["tag"] if t.startswith("final/")}
    assert metric_tags == set(columns)
    for name in columns:
        got = scalars[scalars["tag"] == name].sort_values("step")
        want = [float(r[name]) for r in rows]
        steps = [int(r["env_steps"]) for r in rows]
        assert list(got["step"]) == steps, name
        # TensorBoard keeps float32: the numbers metrics.csv holds, rounded to float32.
        np.testing.assert_array_equal(
            np.asarray(got["value"], np.float32), np.asarray(want, np.float32), err_msg=name
        )


def test_tensorboard_holds_the_final_test_and_the_config(tb_run):
    tbparse = pytest.importorskip("tbparse")
    reader = tbparse.SummaryReader(str(tb_run / "tb"))
    scalars = reader.scalars
    final = {r.tag: r.value for r in scalars[scalars["tag"].str.startswith("final/")].itertuples()}
    best = json.loads((tb_run / "eval.json").read_text())
    last = json.loads((tb_run / "eval_last.json").read_text())
    eas = json.loads((tb_run / "eval_eas.json").read_text())
    assert final == pytest.approx({
        "final/best_failure_rate": best["failure_rate"],
        "final/best_return": best["mean_return"],
        "final/best_eas_failure_rate": eas["failure_rate"],
        "final/best_eas_return": eas["mean_return"],
        "final/last_failure_rate": last["failure_rate"],
        "final/last_return": last["mean_return"],
    }, rel=1e-6, abs=1e-6)
    text = reader.text
    (config,) = text[text["tag"] == "config"]["value"]
    # The config as a Markdown code block: every line indented by four spaces.
    shown = "\n".join(line[4:] for line in config.splitlines())
    assert shown == (tb_run / "config.toml").read_text().rstrip("\n")
