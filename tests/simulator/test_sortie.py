"""The generated sortie: channels, rate, gaps, metadata, determinism."""
import json

import numpy as np
import pytest

from flexid.data.channels import load_channel_set
from flexid.simulator.campaign import SimulatorSettings, SortieSpec, simulate_sorties


def test_frame_has_the_47_canonical_channels_in_order(short_sortie):
    sortie = short_sortie[0]
    names = list(load_channel_set("eolo").channel_names)
    assert list(sortie.frame.columns) == names
    assert len(names) == 47
    assert all(sortie.frame[c].dtype == np.float64 for c in names)
    assert not sortie.frame.isna().any().any()


def test_rate_and_dropouts(short_sortie):
    sortie, record, _, spec = short_sortie
    fs = sortie.metadata["fs_hz"]
    assert fs == 100.0
    steps = np.diff(sortie.time_s)
    normal = steps[steps < 1.5 / fs]
    assert np.allclose(normal, 1.0 / fs)
    assert len(sortie.segments) == 3  # two dropouts
    removed = len(record) - len(sortie.frame)
    assert removed == int(round(0.5 * fs)) + int(round(1.2 * fs))


def test_output_rate_comes_from_settings():
    spec = SortieSpec("fifty", 20.0, 20.0, 100.0, turbulence="light", seed=1, maneuvers=())
    sortie = simulate_sorties([spec], SimulatorSettings(fs_hz=50.0))[0]
    assert sortie.metadata["fs_hz"] == 50.0
    assert len(sortie.frame) == 1000
    assert sortie.metadata["simulator"]["integration_rate_hz"] == 500.0
    assert np.allclose(np.diff(sortie.time_s), 0.02)


def test_metadata(short_sortie):
    sortie = short_sortie[0]
    m = sortie.metadata
    json.dumps(m)  # JSON-compatible
    assert m["aircraft"] == "EOLO (simulated)" and m["source"] == "flexid-simulate"
    for key in ("sortie_id", "date", "fs_hz", "start_time_ns", "configuration", "noise_sigma", "simulator"):
        assert key in m
    assert set(m["noise_sigma"]) == set(sortie.frame.columns)
    cfg = m["configuration"]
    assert cfg["mass_kg"] == 8.87 and cfg["inertia_kgm2"]["Ixx"] == 2.53 and cfg["geometry"]["span_m"] == 4.0
    assert len(m["simulator"]["modes"]) == 4
    positions = json.loads(sortie.attachments["sensor_positions.json"])
    assert len(positions["accelerometers"]) == 19


def test_noise_floor_matches_metadata(short_sortie):
    """Measured minus ideal has the σ the metadata declares (white-noise channels): the sample σ
    of N white samples has a relative sd of 1/sqrt(2N) (0.75 % for the ~8800 logged rows), so it
    must agree within three of those."""
    from flexid.simulator.sensors import ideal_channels

    sortie, record, prepared, _ = short_sortie
    ideal = ideal_channels(record, prepared.structure)
    keep = np.isin(np.arange(len(record)) / 100.0, sortie.time_s)
    for name in ("a05z_mps2", "eps2y_ue", "airspeed_mps", "elevator_deg"):
        residual = sortie.frame[name].to_numpy() - ideal[name][keep]
        assert residual.std() == pytest.approx(sortie.metadata["noise_sigma"][name], rel=3 / np.sqrt(2 * len(residual)))


def test_deterministic_from_seed():
    spec = SortieSpec("det", 30.0, 20.0, 100.0, turbulence="light", seed=42)
    a = simulate_sorties([spec])[0].frame
    b = simulate_sorties([spec])[0].frame
    assert a.equals(b)
    other = SortieSpec("det", 30.0, 20.0, 100.0, turbulence="light", seed=43)
    c = simulate_sorties([other])[0].frame
    assert not np.allclose(a.to_numpy(), c.to_numpy())


def test_batch_equals_single_runs():
    """prange over sorties gives exactly what one-at-a-time runs give."""
    specs = [SortieSpec(f"s{i}", 20.0, 17.0 + 3 * i, 100.0, turbulence="light", seed=i) for i in range(3)]
    together = simulate_sorties(specs)
    alone = [simulate_sorties([s])[0] for s in specs]
    for t, a in zip(together, alone):
        assert t.frame.equals(a.frame)
