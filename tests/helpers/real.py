"""Real footage for the tests: ``../shared/real/`` beside the project (its README names every source).

It is never copied into the project; a clone without it skips these tests, saying so.
"""

from __future__ import annotations

from pathlib import Path

import pytest

#: The shared folder of real frames and recordings, beside the project's checkout.
REAL = Path(__file__).resolve().parents[3] / "shared" / "real"


def real_path(*parts: str) -> Path:
    """``../shared/real/<parts>``, or skip the test saying what is missing and where it was looked for."""
    p = REAL.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"real footage not available: {p} is absent (see ../shared/real/README.md; a clone without "
                    f"../shared skips the tests on real footage)")
    return p
