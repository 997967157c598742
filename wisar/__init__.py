"""wisar-fusion's application layer: the ``wisar`` command line (dispatch to each stage's
commands), the demo that runs every stage on the embedded default, and the simulation drivers.

It sits on top: it may import every stage; no stage imports it.
"""
