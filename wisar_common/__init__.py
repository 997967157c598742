"""wisar-fusion's shared layer: errors, version, argument types, durable file I/O and the file
formats between stages (``wisar_common.formats``).

Everything above imports from here; nothing here imports ``stimuli``, ``study``, ``analysis`` or
the application package ``wisar`` (tests/test_architecture.py checks it).
"""

__version__ = "0.1.0"
