"""``skytool bench reconstruct --seeds``: the rows of several seeds as one, and the option's refusals."""

from __future__ import annotations

import pytest
from conftest import invoke

from skytool.bench.reconstruct import _plot, _spread, combine_seeds


def _row(seed: int, rmse: float, irradiance: float, seconds: float) -> dict:
    sun = {"rel_rmse_cloud": rmse, "rel_rmse_cloud_coarse": rmse / 2, "irradiance_rel": irradiance,
           "coarse_sigma_deg": 4.0, "sun_transmittance": [0.0, seed / 10]}  # fmt: skip
    return {"scene": "cumulus", "quality": "draft", "labels": "truth", "shape": "heaps", "seed": seed,
            "seconds": seconds, "original_sun": sun, "relit": dict(sun, irradiance_rel=-irradiance)}  # fmt: skip


def test_combine_seeds_takes_the_mean_and_the_range_of_every_number():
    rows = [_row(0, 0.30, 0.02, 10.0), _row(1, 0.40, -0.01, 14.0), _row(2, 0.35, 0.05, 12.0)]
    out = combine_seeds(rows)
    assert out["seeds"] == [0, 1, 2] and "seed" not in out
    assert out["scene"] == "cumulus" and out["labels"] == "truth"
    assert out["seconds"] == pytest.approx(12.0)
    assert out["original_sun"]["rel_rmse_cloud"] == pytest.approx(0.35)
    assert out["original_sun"]["irradiance_rel"] == pytest.approx(0.02)
    assert out["relit"]["irradiance_rel"] == pytest.approx(-0.02)
    assert out["original_sun"]["sun_transmittance"] == pytest.approx([0.0, 0.1])
    assert out["range"]["original_sun"]["rel_rmse_cloud"] == pytest.approx((0.30, 0.40))
    assert out["range"]["relit"]["irradiance_rel"] == pytest.approx((-0.05, 0.01))
    assert out["range"]["seconds"] == pytest.approx((10.0, 14.0))
    line = _spread(out, [("original_sun", "irradiance_rel")], ["irradiance"], {"irradiance"})
    assert line.strip() == "over seeds 0,1,2: irradiance -1.0 to +5.0 %"


def test_one_seed_is_its_own_mean_with_no_spread():
    row = _row(3, 0.25, -0.03, 9.0)
    out = combine_seeds([row])
    assert out["original_sun"]["rel_rmse_cloud"] == pytest.approx(0.25) and out["seeds"] == [3]
    assert out["range"]["original_sun"]["rel_rmse_cloud"] == pytest.approx((0.25, 0.25))


@pytest.mark.parametrize("seeds", ["", "a,b", "1,1", "0.5"])
def test_bad_seeds_are_a_usage_error(runner, seeds):
    res = invoke(runner, ["bench", "reconstruct", "--seeds", seeds, "--presets", "draft"])
    assert res.exit_code == 2
    assert "--seeds" in res.output and "Traceback" not in res.output


def test_the_plot_of_several_seeds_is_written(tmp_path):
    rows = [combine_seeds([_row(s, 0.3 + 0.05 * s, 0.02 - 0.03 * s, 10.0 + s) for s in range(3)])]
    rows[0]["labels"] = "classifier"
    rows.append(dict(rows[0], quality="default", seconds=40.0))
    rows.append(dict(rows[0], quality="default", shape="hull", seconds=38.0))  # the solve before the priors
    path = tmp_path / "plot.png"
    _plot(rows, str(path))
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
