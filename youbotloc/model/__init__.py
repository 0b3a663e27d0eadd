"""The pose network: architectures, model files, preprocessing, training, evaluation, export.

Torch is imported only inside this package (and the runtime); the CLI imports it lazily.
"""
