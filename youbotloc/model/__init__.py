"""The pose network: architectures, model files, preprocessing, training, export (evaluation
sits above it and the map: :mod:`youbotloc.evaluate`).

Torch is imported only inside this package (and the runtime); the CLI imports it lazily.
"""
