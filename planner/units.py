"""Unit conversions and physical constants: the one module that declares them.

Every package imports these; none redeclares one. The values are the ones the
project has always flown with (``KT_TO_MPS`` is 0.514444, six figures, not
1852/3600): changing one changes every run, every baseline and every tuned
weight, so do it only together with those.
"""

from __future__ import annotations

G_MPS2 = 9.80665  # standard gravity
KT_TO_MPS = 0.514444  # knot -> m/s
FT_TO_M = 0.3048  # foot -> m (exact)
KT_TO_FPS = 1.6878098571  # knot -> ft/s (1852/3600/0.3048), JSBSim's own unit of speed
