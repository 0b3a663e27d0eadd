"""The simulated youBot world: scene and textures, renderer, routes, the shared world state and
its NTP answers. The device plugins on top of it live in :mod:`youbotloc.drivers.sim`."""
