"""Simulator speed: simulated seconds per wall-clock second, one core and both, and the default
campaign end to end (planning, trims, integration, sensors, MCAP files).

    .venv/bin/python benchmarks/simulate.py            # kernel + default campaign into a temp folder
    .venv/bin/python benchmarks/simulate.py --kernel   # kernel only

The first run of a fresh checkout also compiles the numba kernel (reported separately); later
runs load it from the cache.
"""
from __future__ import annotations

import argparse
import tempfile
import time

from omegaconf import OmegaConf

from flexid.config import compose
from flexid.simulator.campaign import SimulatorSettings, SortieSpec, generate_campaign, integrate, prepare


def kernel_speed() -> None:
    settings = SimulatorSettings()
    warm = [prepare(SortieSpec("warm", 2.0, 20.0, 100.0, seed=0), settings)]
    started = time.perf_counter()
    integrate(warm, settings)  # compiles on a cold cache
    print(f"kernel load/compile: {time.perf_counter() - started:.1f} s")
    for n_sorties in (1, 2, 4):
        specs = [SortieSpec(f"b{i}", 300.0, 16.0 + 2 * i, 120.0, turbulence="light", seed=i) for i in range(n_sorties)]
        prepared = [prepare(s, settings) for s in specs]
        started = time.perf_counter()
        integrate(prepared, settings)
        wall = time.perf_counter() - started
        simulated = sum(s.duration_s for s in specs)
        print(f"{n_sorties} × 300 s sorties at {settings.integration_rate_hz:.0f} Hz RK4: {wall:.2f} s wall, "
              f"{simulated / wall:.0f} simulated s per wall s")


def campaign_time() -> None:
    with tempfile.TemporaryDirectory() as folder:
        cfg = OmegaConf.to_container(compose("simulate", [f"out_dir={folder}"]), resolve=True)
        started = time.perf_counter()
        manifest = generate_campaign(cfg)
        wall = time.perf_counter() - started
    minutes = sum(s["duration_s"] for s in manifest["sorties"]) / 60
    samples = sum(s["samples"] for s in manifest["sorties"])
    print(f"default campaign: {len(manifest['sorties'])} sorties, {minutes:.1f} min, {samples} samples: "
          f"{wall:.1f} s total ({manifest['generation']['simulate_s']:.1f} s simulating), "
          f"{minutes * 60 / wall:.0f} simulated s per wall s end to end")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kernel", action="store_true", help="kernel timing only")
    args = parser.parse_args()
    kernel_speed()
    if not args.kernel:
        campaign_time()
