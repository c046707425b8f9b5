"""The default campaign's plan, its manifest, and the command line."""
import subprocess
import sys

import pytest
import yaml

from flexid.config import compose
from flexid.data.sortie import SortieWarning
from flexid.errors import ConfigError
from flexid.simulator.campaign import (PENDING, campaign_fingerprint, check_output_dir, generate_campaign,
                                      plan_campaign)
from omegaconf import OmegaConf


def _config(overrides=()):
    return OmegaConf.to_container(compose("simulate", list(overrides)), resolve=True)


def test_default_campaign_plan():
    cfg = _config()
    specs, split = plan_campaign(cfg)
    assert 8 <= len(specs) <= 10
    assert all(480 <= s.duration_s <= 900 for s in specs)
    speeds = [s.airspeed_mps for s in specs]
    assert 15 <= min(speeds) and max(speeds) <= 25 and max(speeds) - min(speeds) > 5
    assert len({s.altitude_m for s in specs}) == len(specs)
    assert len({s.turbulence for s in specs}) >= 2
    assert sum(s.mass_kg is not None for s in specs) == 1
    assert sum(bool(s.dropouts) for s in specs) == 2
    for s in specs:
        for _, length in s.dropouts:
            assert 0.3 <= length <= 2.0
    ids = [s.sortie_id for s in specs]
    assert sorted(split["train"] + split["validation"] + split["test"]) == sorted(ids)
    assert split["test"] and split["validation"] and split["train"]
    assert len({s.seed for s in specs}) == len(specs)


@pytest.mark.parametrize("n, validation, test", [(5, ["eolo-sim-04"], ["eolo-sim-05"]), (3, [], ["eolo-sim-03"]),
                                                  (8, ["eolo-sim-07"], ["eolo-sim-08"])])
def test_a_campaign_smaller_than_the_split_still_has_a_validation_sortie_from_four_on(n, validation, test):
    _, split = plan_campaign(_config([f"campaign.n_sorties={n}"]))
    assert split["validation"] == validation and split["test"] == test
    assert len(split["train"]) == n - len(validation) - len(test)


def test_plan_is_deterministic_and_seeded():
    a, _ = plan_campaign(_config())
    b, _ = plan_campaign(_config())
    c, _ = plan_campaign(_config(["seed=1"]))
    assert a == b
    assert a != c


def test_fingerprint_ignores_the_output_folder():
    assert campaign_fingerprint(_config(["out_dir=/a"])) == campaign_fingerprint(_config(["out_dir=/b"]))
    assert campaign_fingerprint(_config()) != campaign_fingerprint(_config(["campaign.n_sorties=3"]))


def test_refuses_to_overwrite_a_different_campaign(tmp_path):
    (tmp_path / "manifest.yaml").write_text(yaml.safe_dump({"fingerprint": "something-else", "sorties": []}))
    with pytest.raises(ConfigError, match="different campaign"):
        check_output_dir(tmp_path, "mine", overwrite=False)
    assert check_output_dir(tmp_path, "mine", overwrite=True) is False
    (tmp_path / "manifest.yaml").unlink()
    (tmp_path / "stray.mcap").write_bytes(b"")
    with pytest.raises(ConfigError, match="no manifest"):
        check_output_dir(tmp_path, "mine", overwrite=False)
    # sortie files and the marker of an interrupted generation: this campaign's may be redone, another's not
    (tmp_path / PENDING).write_text(yaml.safe_dump({"fingerprint": "mine"}))
    assert check_output_dir(tmp_path, "mine", overwrite=False) is False
    with pytest.raises(ConfigError, match="interrupted generation of a different campaign"):
        check_output_dir(tmp_path, "yours", overwrite=False)


def test_small_campaign_round_trip(tmp_path, monkeypatch, capsys):
    from flexid.data.sortie_file import read_sortie

    cfg = _config([f"out_dir={tmp_path}", "campaign.n_sorties=2", "campaign.duration_s=30",
                   "campaign.dropouts.sorties=[1]"])
    monkeypatch.setenv("FLEXID_PROGRESS", "1")  # as on a terminal
    manifest = generate_campaign(cfg)
    drawn = capsys.readouterr().err  # the kernel's sorties counted as they land, then their writing
    assert "flying" in drawn and "2/2" in drawn and "writing" in drawn
    monkeypatch.delenv("FLEXID_PROGRESS")
    on_disk = yaml.safe_load((tmp_path / "manifest.yaml").read_text())
    assert on_disk["fingerprint"] == manifest["fingerprint"] and on_disk["simulated"] is True
    assert not (tmp_path / PENDING).exists()  # the marker of a generation in progress goes with the manifest
    assert sorted(on_disk["split"]["train"] + on_disk["split"]["test"]) == ["eolo-sim-01", "eolo-sim-02"]
    with pytest.warns(SortieWarning, match="3 logging gap"):
        sortie = read_sortie(tmp_path / "eolo-sim-01.mcap")
    assert sortie.frame.shape[1] == 47 and sortie.metadata["fs_hz"] == 100.0
    assert len(sortie.segments) == 4  # three dropouts
    assert sortie.metadata["noise_sigma"]["q_dps"] > 0
    assert "sensor_positions.json" in sortie.attachments
    # the same campaign again is a no-op; a different one is refused
    assert generate_campaign(cfg)["fingerprint"] == manifest["fingerprint"]
    other = dict(cfg, seed=cfg["seed"] + 1)
    with pytest.raises(ConfigError):
        generate_campaign(other)


@pytest.mark.slow
def test_command_line(tmp_path):
    out = tmp_path / "sim"
    result = subprocess.run(
        [sys.executable, "-m", "flexid.cli.simulate", f"out_dir={out}", "campaign.n_sorties=2", "campaign.duration_s=60"],
        capture_output=True, text=True, cwd=tmp_path, timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in out.iterdir()) == ["eolo-sim-01.mcap", "eolo-sim-02.mcap", "manifest.yaml"]
    assert not (tmp_path / "outputs").exists()  # Hydra leaves no run folder behind
    again = subprocess.run(
        [sys.executable, "-m", "flexid.cli.simulate", f"out_dir={out}", "campaign.n_sorties=3", "campaign.duration_s=60"],
        capture_output=True, text=True, cwd=tmp_path, timeout=300,
    )
    assert again.returncode == 2 and "different campaign" in again.stderr
