"""The simulated youBot: the world (scene and textures, renderer, routes, the shared world state
and its NTP answers) and, above it, the ``sim`` backends of the base (:mod:`.base`), arm
(:mod:`.arm`) and camera (:mod:`.camera`) kinds.

All three share one :class:`~youbotloc.sim.world.SimWorld` through the device context, so the
camera sees where the base really is and how the arm really stands. Base and arm samples are
stamped on the simulated youBot PC's clock (``"remote"``), as they would be when they come from
the youBot PC through the shim; ground truth and camera frames on the host clock (``ctx.clock``).

In virtual time (``sim.realtime: false`` with every device simulated) the camera's capture
thread is a participant of the :class:`~youbotloc.clock.VirtualClock`; so must be every other
thread that waits on the clock while the simulation runs, or time will race ahead of it.

The sim sits above the drivers: it imports them, they never import it.
"""
