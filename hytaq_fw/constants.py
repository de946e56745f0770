"""Physical constants shared by the estimators and controllers."""

from __future__ import annotations

#: Standard gravity (m/s^2).
GRAVITY_MPS2 = 9.80665
