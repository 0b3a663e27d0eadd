# youbotloc set-up: a real KUKA youBot with a ZED on the gripper and a Jetson on the base.
#
# Wiring (as in the thesis): the base and arm are driven by the youBot's own PC, which runs
# `youbotloc shim` (see deploy/youbotloc-shim.service); the ZED is plugged into the Jetson, which
# runs this config. Stamps from the youBot PC are corrected with NTP measurements against it.
name: lab-youbot

# Base odometry arrives from the youBot PC through the shim. To read the base directly
# from the Jetson instead, use plugin: ethercat (params: interface: eth0) or tmcl_serial / tmcl_can.
# The link is authenticated with a pre-shared key (`youbotloc shim keygen --out shim.key`,
# mode 0600); the youBot PC's config names the same file in its `shim: {key: ...}` section.
base:
  plugin: shim
  params:
    host: 192.168.1.20          # the youBot PC, where `youbotloc shim --bind 192.168.1.20` runs
    port: 47800
    key: /etc/youbotloc/shim.key

arm:
  plugin: shim
  params:
    host: 192.168.1.20
    port: 47800
    key: /etc/youbotloc/shim.key

camera:
  plugin: v4l2
  params:
    device: auto                # find the ZED by its USB ids; or /dev/v4l/by-id/usb-Stereolabs...
    mode: VGA                   # 1344x376 side by side; HD720 needs USB 3
    fps: 30
    pixel_format: YUYV
    eye: left                   # the thesis used the left image

timesync:
  remote: 192.168.1.20:123      # the youBot PC (chrony, or the shim's own NTP responder)
  interval_s: 2.0
  max_offset_ms: 5.0

# The camera's pose on the gripper (the 3D-printed link), measured on the robot.
camera_mount:
  xyz: [0.0, 0.0, 0.10]         # metres, in arm_link_5
  rpy: [0.0, 0.0, 0.0]          # radians

# Named arm poses in driver/URDF joint angles (radians). `youbotloc arm-pose save NAME` adds
# the current pose here, keeping these comments.
arm_poses:
  viewing: [2.9496, 0.65, -1.85, 3.25, 2.9234]
  candle: [2.9496, 1.1345, -2.5482, 1.7890, 2.9234]
  rest: [0.11, 0.11, -0.12, 0.12, 0.21]

arm_safety:
  margin_rad: 0.05              # stay this far inside the driver's joint limits
  max_speed_rad_s: 0.3
  tolerance_rad: 0.02

recorder:
  out_dir: /var/lib/youbotloc/sessions
  image_format: jpeg
  jpeg_quality: 90

# Every stage has its section; each key is also a flag of its command, which overrides it
# (`youbotloc config show SECTION` prints the effective values and where each came from).
dataset_build:                  # youbotloc dataset build
  tolerance_s: 0.1              # --tolerance-s: the largest gap between two label samples
  split:
    pattern: train:60s,skip:2s,select:14s,skip:2s,test:20s,skip:2s

train:
  architecture: hybrid          # --arch

runtime:
  model: /var/lib/youbotloc/models/model.pt   # where deploy/install.sh --model puts it
  backend: auto                 # onnxruntime with TensorRT/CUDA when present, else torch
  fusion:
    enabled: true
  pose_guard:
    mode: refuse                # do not publish when the arm is not at the model's viewing pose

sinks:
  - plugin: ros2
    params:
      topic: /youbotloc/pose
  - plugin: jsonl
    params: {path: /var/lib/youbotloc/poses.jsonl}
