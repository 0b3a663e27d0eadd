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
