"""Channel sets and feature assembly."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hydra.errors import ConfigCompositionException

from flexid.config import compose
from flexid.data.channels import ChannelSet, load_channel_set, wrap_deg
from flexid.errors import ChannelError


@pytest.fixture(scope="module")
def eolo():
    return load_channel_set("eolo")


def test_eolo_counts_follow_the_study(eolo):
    # 47 logged signals (eq. 8); psi as (sin, cos) gives 48 features: 5 controls + 43 response.
    assert len(eolo.channel_names) == len(eolo.inputs) == 47
    assert len(eolo.feature_names) == 48
    groups = [s.group for s in eolo.specs]
    assert {g: groups.count(g) for g in dict.fromkeys(groups)} == {
        "controls": 5, "air_data": 4, "inertial": 9, "acc_rw": 10, "acc_cw": 3, "acc_lw": 10, "str_lw": 6}
    assert len(eolo.outputs) == 13 and len(eolo.target_names) == 14
    assert [s.name for s in eolo.specs if s.wraps] == ["psi_deg"]


def test_feature_order_is_schema_order_with_psi_split_in_place(eolo):
    names = eolo.feature_names
    assert names[:5] == ("throttle_pct", "aileron_lh_deg", "aileron_rh_deg", "rudder_deg", "elevator_deg")
    i = names.index("psi_sin")
    assert names[i - 1] == "theta_deg" and names[i + 1] == "psi_cos" and names[i + 2] == "p_dps"
    assert names[-1] == "eps4y_ue" and "psi_deg" not in names


def test_features_are_float32_in_order(eolo):
    n = 7
    frame = pd.DataFrame({c: np.full(n, float(k)) for k, c in enumerate(eolo.channel_names)})
    frame["psi_deg"] = 90.0
    x = eolo.features(frame.iloc[:, ::-1])  # frame column order must not matter
    assert x.dtype == np.float32 and x.shape == (n, 48)
    expected = [float(k) for k, c in enumerate(eolo.channel_names) if c != "psi_deg"]
    i = eolo.feature_names.index("psi_sin")
    np.testing.assert_allclose(np.delete(x[0], [i, i + 1]), expected)
    np.testing.assert_allclose(x[0, i:i + 2], [1.0, 0.0], atol=1e-7)


@pytest.mark.parametrize("psi", [-179.9, 179.9, 180.0, 0.0, 359.9, 360.0, -90.0, 45.0])
def test_heading_round_trips_through_sin_cos(eolo, psi):
    frame = pd.DataFrame({c: [1.0] for c in eolo.channel_names})
    frame["psi_deg"] = psi
    decoded = eolo.decode_targets(eolo.targets(frame))["psi_deg"].iloc[0]
    assert -180.0 < decoded <= 180.0
    assert abs(wrap_deg(decoded - psi)) < 1e-4


def test_heading_features_are_continuous_across_the_wrap(eolo):
    frame = pd.DataFrame({c: np.zeros(2) for c in eolo.channel_names})
    frame["psi_deg"] = [179.5, -179.5]  # a 1-degree turn through south
    y = eolo.targets(frame)
    assert np.abs(np.diff(y, axis=0)).max() < 0.02


def test_wrap_deg_range():
    np.testing.assert_allclose(wrap_deg([180, -180, 540, 360, -190, 0]), [180, 180, 180, 0, 170, 0])


def test_rigid_set_is_controls_air_data_inertial():
    rigid = load_channel_set("rigid")
    assert len(rigid.inputs) == 18 and len(rigid.feature_names) == 19
    assert {rigid.spec(n).group for n in rigid.inputs} == {"controls", "air_data", "inertial"}
    assert rigid.outputs == load_channel_set("eolo").outputs


def test_the_ablation_sets_are_the_rigid_set_plus_one_kind_of_wing_signal():
    rigid = load_channel_set("rigid")
    groups = {"strain": {"str_lw"}, "accel": {"acc_rw", "acc_cw", "acc_lw"}}
    for name, wing in groups.items():
        channels = load_channel_set(name)
        assert channels.inputs[:len(rigid.inputs)] == rigid.inputs and channels.outputs == rigid.outputs
        added = channels.inputs[len(rigid.inputs):]
        assert {channels.spec(n).group for n in added} == wing
        assert len(added) == sum(s.group in wing for s in channels.specs)  # all of that kind
        assert channels.free_run_mode == "wing-aided" and channels.measured_responses == added


def test_simulation_mode_predicts_every_response_the_set_reads(eolo):
    assert eolo.free_run_mode == "wing-aided" and len(eolo.measured_responses) == 29  # 23 accelerometers, 6 gauges
    assert eolo.scored == eolo.outputs
    simulated = load_channel_set("eolo", overrides=["channels.free_run_mode=simulation"])
    assert simulated.inputs == eolo.inputs and simulated.free_run_mode == "simulation"
    assert simulated.outputs == eolo.outputs + eolo.measured_responses  # declared first, then the responses
    assert simulated.scored == eolo.outputs and simulated.measured_responses == ()
    # inputs minus outputs: the controls alone, which free-run reads measured
    assert {simulated.spec(n).group for n in simulated.inputs if n not in simulated.outputs} == {"controls"}
    # the rigid set has no response beyond its outputs: simulation already, in either mode
    rigid = load_channel_set("rigid", overrides=["channels.free_run_mode=simulation"])
    assert rigid.outputs == load_channel_set("rigid").outputs and load_channel_set("rigid").free_run_mode == "simulation"
    with pytest.raises(ChannelError, match="free_run_mode='simulate'; expected one of wing_aided, simulation"):
        load_channel_set("eolo", overrides=["channels.free_run_mode=simulate"])


def test_misspelt_channel_fails_naming_it():
    with pytest.raises(ChannelError, match=r"unknown channel 'q_degps' in outputs; did you mean 'q_dps'"):
        load_channel_set("eolo", overrides=["channels.outputs=[airspeed_mps,q_degps]"])
    with pytest.raises(ChannelError, match="unknown channel 'a20z_mps2' in inputs"):
        load_channel_set("eolo", overrides=["channels.inputs=[a20z_mps2]"])


def test_misspelt_schema_key_fails_at_composition():
    with pytest.raises(ConfigCompositionException, match="outputz"):
        compose("channels/eolo", overrides=["channels.outputz=[q_dps]"])


def test_unknown_set_and_bad_group():
    with pytest.raises(ChannelError, match="no channel set 'eolo2'"):
        load_channel_set("eolo2")
    cfg = compose("channels/eolo").channels
    cfg.channels[0].group = "engine"
    with pytest.raises(ChannelError, match="throttle_pct' is in group 'engine', which has no topic"):
        ChannelSet.from_config(cfg)


def test_frame_missing_a_channel(eolo):
    frame = pd.DataFrame({c: [0.0] for c in eolo.channel_names if c != "eps2y_ue"})
    with pytest.raises(ChannelError, match="eps2y_ue"):
        eolo.features(frame)


@pytest.mark.parametrize("name", sorted(p.stem for p in (Path(__file__).resolve().parents[2] / "conf" / "channels")
                                        .glob("*.yaml")))
def test_every_channel_set_builds_in_both_free_run_modes(name):
    for mode in ("wing_aided", "simulation"):
        channels = load_channel_set(name, overrides=[f"channels.free_run_mode={mode}"])
        assert channels.name == name and set(channels.scored) <= set(channels.outputs)
        assert set(channels.required) <= set(channels.channel_names)
        if mode == "simulation":
            assert channels.free_run_mode == "simulation"
