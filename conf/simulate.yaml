# flexid-simulate: the simulated EOLO flight-test campaign (SPEC §4). Deterministic from `seed`.
# Regenerate:  flexid-simulate            (writes data/eolo_sim/, ~1 min on two cores)
# Small test:  flexid-simulate out_dir=/tmp/x campaign.n_sorties=2 campaign.duration_s=60
defaults:
  - override hydra/job_logging: none
  - override hydra/hydra_logging: none
  - _self_

hydra:
  run:
    dir: .          # no outputs/<date> folder in the repository
  output_subdir: null

out_dir: data/eolo_sim
overwrite: false    # refuse to replace a different campaign already in out_dir
seed: 20240603
fs_hz: 100                     # logged sample rate; the integration rate is a multiple of it
min_integration_rate_hz: 500   # RK4 at the first multiple of fs_hz at or above this

campaign:
  name: eolo_sim
  id_prefix: eolo-sim-
  n_sorties: 9
  duration_s: null                 # set to fly every sortie this long (tests); null: drawn per sortie
  duration_range_s: [480, 900]     # 8-15 minutes
  speed_range_mps: [15, 25]        # initial trim speeds are spread evenly over the band
  altitude_range_m: [60, 250]
  turbulence_levels: [light, calm, light, moderate, light, light, calm, moderate, light]  # cycled
  min_speed_for_moderate_mps: 19.0  # slower sorties fly moderate turbulence as light (stall margin)
  mass_variant: {sortie: 6, mass_kg: 9.6, cg_offset_m: [-0.02, 0.0, 0.0]}  # ballast, CG 2 cm aft
  dropouts: {sorties: [3, 8], per_sortie: 3, duration_range_s: [0.3, 2.0]}
  split: {validation: [7], test: [8, 9]}  # sortie numbers (1-based); the rest train
  start_date: "2024-06-03"
  maneuvers: null                  # null: the whole library (simulator/maneuvers.py MANEUVERS)

modes:  # first symmetric/antisymmetric bending, first torsion, in-plane (SPEC §4 bands)
  - {kind: symmetric_bending, frequency_hz: 4.0, damping_ratio: 0.02}
  - {kind: antisymmetric_bending, frequency_hz: 8.0, damping_ratio: 0.02}
  - {kind: torsion, frequency_hz: 22.0, damping_ratio: 0.025}
  - {kind: in_plane, frequency_hz: 11.0, damping_ratio: 0.015}

noise: {}      # overrides of simulator.sensors.NoiseModel fields, e.g. noise.strain_ue=5
autopilot: {}  # overrides of simulator.autopilot.AutopilotGains fields
