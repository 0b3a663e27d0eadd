# youbotloc set-up: the simulated youBot (the embedded default, spelled out).
# Every device is the `sim` plugin, so time is virtual: recording an hour takes only as long
# as rendering it. Run:  youbotloc -c examples/sim.yaml sim --seconds 10
name: sim-youbot

base:
  plugin: sim
arm:
  plugin: sim
camera:
  plugin: sim

sim:
  seed: 0
  route: shuttle              # back and forth along the lab (11 m x 1.5 m path)
  remote_clock_offset_s: 0.35 # the simulated youBot PC is 350 ms ahead of the Jetson...
  remote_clock_drift_ppm: 20  # ...and gains 20 us per second

timesync:
  remote: sim                 # measure the simulated youBot PC's clock over (simulated) NTP

sinks:
  - plugin: jsonl
    params: {path: "-"}       # poses as JSON lines on stdout

runtime:
  localizer:
    # geometric localization against a stereo map (youbotloc map build DATASET --out MAP):
    # record with camera.params.stereo: true, build the dataset and the map, then enable it
    # here or pass `youbotloc run --map MAP`.
    enabled: false
    map: maps/sim-lab.npz
    map_sha256: null          # pin the map file: its SHA-256 as `map build` prints it
    max_fix_age_s: 1.0        # fixes for older frames are stale: counted, not fused
    min_sigma_xy_m: 0.005     # floor of the map fixes' covariance
