"""A campaign run's replay is the table's flight: every setting of the campaign, air data included."""
import numpy as np
import pytest

from tailsitter_opt.campaign.montecarlo import montecarlo

# a short cruise in moderate turbulence with a narrow band: a few seconds, and some runs fail
SMALL = dict(runs=3, batch=3, turbulence="moderate", wind_max=5.0, seed=2, duration=1.5, jit=False, chunk_s=0.5,
             band_m=0.25)


def _altitude_error_max(res, row):
    """The largest |p_d - p_d,ref| of a replayed flight up to the run's failure (the table's metric),
    computed here from the flight alone."""
    e = np.abs(res.x[:, res.state_names.index("p_d")] - res.command[:, 3])
    if not row["success"]:
        e = e[: int(round(row["failure_time_s"] / (res.t[1] - res.t[0]))) + 1]
    return float(np.max(e))


@pytest.mark.parametrize("controller, air_data", [("robust", "noisy probe"), ("robust", "mean wind"),
                                                  ("paper", None)])
def test_replay_flies_the_tables_flight_bit_for_bit(veh, controller, air_data):
    r = montecarlo(veh, "cruise", controller=controller, air_data=air_data, **SMALL)
    for row in r.rows:
        res = r.replay(veh, row["run"])
        assert _altitude_error_max(res, row) == row["altitude_error_max_m"], (row["run"], row["failure_reason"])
    if air_data == "noisy probe":
        assert not all(row["success"] for row in r.rows)       # a failed run's replay is compared up to its failure
        assert r.settings["air_data_model"] == {"source": "probe", "lag_s": 0.05, "noise_mps": 0.5, "bias_mps": 0.3}


def test_replay_of_settings_without_the_air_data_model_uses_the_named_air_data(veh):
    # settings recorded before the air data's fields were: the description names one of the shipped air data
    from tailsitter_opt.campaign.replay import campaign_spec
    from tailsitter_opt.sim.robust import NOISY_PROBE
    r = montecarlo(veh, "hover", controller="robust", air_data="noisy probe", **{**SMALL, "runs": 1, "batch": 1,
                                                                              "duration": 0.1})
    s = {k: v for k, v in r.settings.items() if k != "air_data_model"}
    assert campaign_spec(veh, s).air_data == NOISY_PROBE
    with pytest.raises(ValueError, match="air data"):
        campaign_spec(veh, {**s, "air_data": "probe: lag 20 ms, noise 0.1 m/s, bias 0 m/s (per NED axis, 1 sigma)"})
    # the summary carries the intervals
    from tailsitter_opt.campaign.stats import wilson_interval
    d = r.to_dict()
    assert d["ci95"]["success_rate"] == list(wilson_interval(sum(row["success"] for row in r.rows), 1))
    assert "95 % CI" in r.summary() and "Wilson" in r.summary()
    assert len(r.success_grid()["success_ci95"]) == len(r.success_grid()["runs"])
