"""What a threshold will show: the share of IR pixels it paints, frame by frame, and warnings.

A threshold that paints nothing turns the combined display into the visible
video alone; one that paints a large share of every frame paints the
background, not warm bodies (a person seen from the air is well under 1 %
of the frame). ``wisar fuse``, ``wisar check`` and ``wisar run --check``
tally every frame of a video with :class:`PaintedTally` and say so
(docs/fusion.md, "What a threshold will show").
"""

from __future__ import annotations

from dataclasses import dataclass

#: A video whose threshold paints more than this share of the IR pixels on average is warned about.
MAX_PAINTED_SHARE = 0.05
#: The highest grey level a threshold takes (the tie rule: a saturated pixel, 255, is hot).
TOP_THRESHOLD = 254


@dataclass
class PaintedTally:
    """Running tally of the painted share of one video's frames.

    Attributes
    ----------
    frames : int
        Frames tallied.
    total_share, max_share : float
        Sum and maximum of the per-frame share of IR pixels with I > t (0-1).
    blank_frames : int
        Frames on which nothing is painted.
    capped_frames : int
        Frames on which the rule's own threshold (the scene rule's
        ``median + K sigma``, or a percentile) reached the top grey level, so
        that only saturated pixels (255) are painted.
    worst_wanted : float
        The highest threshold the rule asked for on a capped frame, grey levels
        (above 254 means: above every grey level).
    """

    frames: int = 0
    total_share: float = 0.0
    max_share: float = 0.0
    blank_frames: int = 0
    capped_frames: int = 0
    worst_wanted: float = 0.0

    def add(self, share: float, threshold: int, wanted: float) -> None:
        """One frame: its painted share (0-1), its threshold t, and the rule's value before the 0-254 clamp."""
        self.frames += 1
        self.total_share += share
        self.max_share = max(self.max_share, share)
        self.blank_frames += share == 0.0
        if threshold >= TOP_THRESHOLD and wanted >= TOP_THRESHOLD:
            self.capped_frames += 1
            self.worst_wanted = max(self.worst_wanted, wanted)

    @property
    def mean_share(self) -> float:
        return self.total_share / self.frames if self.frames else 0.0

    def summary(self) -> str:
        """One phrase: the mean and largest share painted and the frames with nothing painted."""
        return (f"paints {100 * self.mean_share:.2f} % of the IR pixels on average (at most "
                f"{100 * self.max_share:.2f} %), nothing on {self.blank_frames} of {self.frames} frames")

    def warnings(self, *, max_share: float = MAX_PAINTED_SHARE) -> list[str]:
        """What the viewer would see wrong, one sentence each (empty: nothing to warn about)."""
        out = []
        if self.frames and self.blank_frames == self.frames:
            out.append(f"the threshold paints nothing on any of the {self.frames} frames: the combined display "
                       f"would show no heat at all; lower the threshold, or use 'scene' or 'pNN'")
        elif self.capped_frames:
            above = " (above every grey level)" if self.worst_wanted > 255 else ""
            out.append(f"the threshold rule asked for up to {self.worst_wanted:.0f}{above} on {self.capped_frames} of "
                       f"{self.frames} frames, so only saturated pixels (255) are painted there; check the IR "
                       f"gain (a min-max gain leaves a few pixels at 255) or use a lower threshold")
        if self.mean_share > max_share:
            out.append(f"the threshold paints {100 * self.mean_share:.1f} % of the IR pixels on average, more than "
                       f"{100 * max_share:g} %: it paints the background, not warm bodies; raise it (or K of "
                       f"'scene:K')")
        return out
