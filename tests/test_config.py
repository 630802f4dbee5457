"""Configuration: keyword parsing, validation, and the observed time scale."""

import numpy as np
import pytest

from fireevac.config import ConfigError, SimConfig
from fireevac.core.sim import Sim


def test_sections_and_double_underscore_keys():
    cfg = SimConfig.from_kwargs(fire={"p_fire": 0.3}, llr__speed=3, max_steps=50)
    assert cfg.fire.p_fire == 0.3 and cfg.llr.speed == 3 and cfg.max_steps == 50
    assert cfg.alpha == pytest.approx(1 / 3)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"p_fir": 0.1}, "unknown configuration key 'p_fir'"),
        ({"fire__p_fir": 0.1}, "did you mean fire.p_fire"),
        ({"fire__p_fire": "abc"}, r"fire.p_fire must be a finite number in \[0, 1\], got 'abc'"),
        ({"max_steps": 1.5}, r"max_steps must be an integer >= 1 and <= 1000000000, got 1.5"),
        ({"stop_on_capture": 1}, "stop_on_capture must be true or false, got 1"),
        ({"fire__p_fire": 1.5}, r"fire.p_fire must be a finite number in \[0, 1\], got 1.5"),
        ({"rescuers": ("hlr", "ufo")}, "rescuers must be"),
    ],
)
def test_bad_configuration_is_refused_with_a_clear_message(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        SimConfig.from_kwargs(**kwargs)


def test_observed_time_uses_obs_time_horizon():
    zero = np.zeros((1, 5))
    for horizon, expected in ((None, 3 / 200), (100, 3 / 100)):
        sim = Sim(1, config=SimConfig(max_steps=200, stop_on_capture=False, obs_time_horizon=horizon))
        sim.reset(0)
        for _ in range(3):
            sim.step(zero, auto_reset=False)
        if sim.state.done[0]:
            pytest.skip("episode ended before step 3")
        assert sim.obs_vector[0, -1] == pytest.approx(expected)
