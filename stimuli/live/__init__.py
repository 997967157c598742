"""``wisar live``'s engine, without a window (no pygame here): the two streams and what is done with them.

- :mod:`stimuli.live.sources`: V4L2 devices, FFmpeg URLs and replayed files, read on their own
  threads, every frame stamped on arrival, the newest kept in a ring, reconnection.
- :mod:`stimuli.live.pairing`: the newest pair by stamps and IR lag, counts and latencies, the live
  lag estimate (the method of ``wisar sync``).
- :mod:`stimuli.live.refine`: the on-the-fly registration correction (ECC on gradient images).
- :mod:`stimuli.live.record`: ``--record``: raw segments and stamps.
- :mod:`stimuli.live.view`: the display's settings, keys, composition and status line.
- :mod:`stimuli.live.app`: all of it together for a window to drive (``study.live_window``).

See docs/live.md.
"""
