"""Plotting: the only part of pmpc_edu that imports matplotlib.

Every function has the form ``plot_*(ax_or_fig, data, **style) -> axes``. ``figures`` draws the
paper's Figures 4-11 from simulation results; ``course`` draws the lessons' pictures;
``montecarlo`` draws the formulation comparisons; ``animation`` animates the receding horizon;
``explore`` draws the pictures behind the lessons' sliders (:mod:`pmpc_edu.widgets`);
``tube`` the covariance tube and back-off along the horizon of one step; ``calibration`` the
conditional violation rate against eps; ``solver`` the cone program, an interior-point run and
the multipliers along the horizon (lesson 12).
"""

from .animation import *  # noqa: F403
from .animation import __all__ as _animation_all
from .calibration import *  # noqa: F403
from .calibration import __all__ as _calibration_all
from .course import *  # noqa: F403
from .course import __all__ as _course_all
from .explore import *  # noqa: F403
from .explore import __all__ as _explore_all
from .figures import *  # noqa: F403
from .figures import __all__ as _figures_all
from .montecarlo import *  # noqa: F403
from .montecarlo import __all__ as _montecarlo_all
from .solver import *  # noqa: F403
from .solver import __all__ as _solver_all
from .tube import *  # noqa: F403
from .tube import __all__ as _tube_all

__all__ = (
    list(_course_all)
    + list(_figures_all)
    + list(_montecarlo_all)
    + list(_animation_all)
    + list(_explore_all)
    + list(_tube_all)
    + list(_calibration_all)
    + list(_solver_all)
)
