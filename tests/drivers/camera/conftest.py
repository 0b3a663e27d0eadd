"""The fake V4L2 world as a fixture for the camera tests."""

from tests.drivers.camera.v4l2world import world  # noqa: F401
