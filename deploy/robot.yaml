# /etc/youbotloc/robot.yaml on the Jetson: the real youBot with a ZED on the gripper.
# install.sh copies this file once (an existing one is kept); edit it there, then
# 'sudo systemctl restart youbotloc'. Check it with 'youbotloc -c /etc/youbotloc/robot.yaml doctor'.
name: youbot-lab

# the youBot PC streams base and arm samples (youbotloc-shim.service there). Every datagram
# is authenticated with the key both machines hold (mode 0600, owned by youbotloc); make it
# once with 'sudo youbotloc shim keygen --out /etc/youbotloc/shim.key' and copy it over.
base:
  plugin: shim
  params: {host: 192.168.10.2, port: 47800, key: /etc/youbotloc/shim.key}
arm:
  plugin: shim
  params: {host: 192.168.10.2, port: 47800, key: /etc/youbotloc/shim.key}
# read by 'youbotloc shim' when it runs with this file (the youBot PC): the same key
shim:
  key: /etc/youbotloc/shim.key

# the ZED as a plain UVC camera: VGA side by side, left eye, like the training recordings
camera:
  plugin: v4l2
  params:
    device: /dev/zed
    mode: VGA
    fps: 30
    eye: left

sinks:
  - plugin: ros2
    params:
      topic: /youbotloc/pose
      raw_topic: /youbotloc/pose_cnn
      frame_id: map
      odom_frame: odom
      tf: map_odom
  - plugin: udp
    params: {host: 127.0.0.1, port: 5600}

runtime:
  model: /var/lib/youbotloc/models/model.pt
  backend: auto        # onnxruntime (TensorRT / CUDA provider) when installed, else torch
  device: auto
  fp16: true
  publish_raw: true
  watchdog: true
  status_interval_s: 5.0
  pose_guard:
    mode: refuse       # quote it if you write off: "off"
    tolerance_rad: 0.05
  fusion:
    enabled: true
    odom_rate_hz: 50
    gate_chi2: 16.0
    cnn_sigma_xy_m: 0.10
    cnn_sigma_yaw_rad: 0.05
