# The simulated youBot set up for the README's typical session: each step takes seconds to a
# minute on a 2-core CPU (the embedded default records 30 frames a second of one 672x376 eye
# and trains at 336x188: hours). What differs from the default (examples/sim.yaml):
name: sim-session

camera:
  plugin: sim
  params:
    fps: 1.25         # few frames a second over a long drive: every place seen many times
    stereo: true      # both eyes: the map needs the right one
    scale: 0.5        # 336 x 188 per eye

recorder:
  base_rate_hz: 20.0      # odometry samples a second (labels come from the sim's truth)

dataset_build:
  split:
    # the demo's time blocks: in every 50 s, 24 s train, 6 s select, 14 s test
    pattern: train:24s,skip:2s,select:6s,skip:2s,test:14s,skip:2s

train:
  architecture: thesis    # the thesis's network; hybrid is better and about 2x slower
  input_width: 80
  input_height: 45
  batch_size: 16
  epochs: 10
  device: cpu

map:
  max_keyframes: 300      # bounds map build time

sinks: []                 # run --jsonl / --udp choose where poses go
