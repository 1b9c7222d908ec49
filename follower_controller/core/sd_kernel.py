"""The output columns of the compiled distance backends, under their old name.

The steepest-descent estimator is C++ (``_sd_estimator.cpp``, driven by :mod:`.sd_distance`);
its columns live in :mod:`.sd_layout`. This module only keeps the import of
``fast_kernels`` working until that file imports them from :mod:`.sd_layout`.
"""

from follower_controller.core.sd_layout import (  # noqa: F401 (re-exported)
    OUT_COLS, OUT_D, OUT_NORMAL, OUT_P_OBSTACLE, OUT_P_ROBOT, OUT_VELOCITY)
