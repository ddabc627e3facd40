"""Parameter identification: fit model parameters to target curves, with multi-start and profiles.

- :mod:`.targets`: target samples (CSV or arrays) and their checks;
- :mod:`.free`: which keys can be freed, their scaling and bounds;
- :mod:`.experiments`: one or several experiments (targets with their own parameter files);
- :mod:`.residuals`: the weighted residuals and Jacobian from the solver's forward-sensitivity march;
- :mod:`.lsq`: bounded least squares (SciPy's, with MINPACK's tests of convergence);
- :mod:`.problem`: the single-shooting NLP for IPOPT (``optimizer="ipopt"``);
- :mod:`.engines`: either optimiser behind one interface;
- :mod:`.starts`: Latin-hypercube starts, in this process or in worker processes;
- :mod:`.profile`: profile likelihood and identifiability classes;
- :mod:`.identifiability`: what the data determine, in words, and what would help;
- :mod:`.statistics`: noise levels, the Gauss-Newton covariance, Student's t, chi-square, thresholds;
- :mod:`.result`, :mod:`.report`: :class:`FitResult`, its table and files;
- :mod:`.fit`: :func:`fit`, in stages; :mod:`.sampling`: :func:`sample`.
"""

from ..errors import FitError, TargetError
from .experiments import Experiment
from .fit import MAX_ITERATIONS, MAX_TIME, fit
from .free import BoundError, FreeParameter, fittable_keys
from .identifiability import IdentifiabilityReport
from .profile import IDENTIFIABLE, PRACTICAL, STRUCTURAL, UNRESOLVED, Profile
from .result import FitResult
from .sampling import sample
from .starts import latin_hypercube
from .statistics import chi2_quantile, covariance, profile_threshold, t_quantile
from .targets import Targets, read_targets

__all__ = ["IDENTIFIABLE", "MAX_ITERATIONS", "MAX_TIME", "PRACTICAL", "STRUCTURAL", "UNRESOLVED", "BoundError",
           "Experiment", "FitError", "FitResult", "FreeParameter", "IdentifiabilityReport", "Profile", "TargetError",
           "Targets",
           "chi2_quantile", "covariance", "fit", "fittable_keys", "latin_hypercube", "profile_threshold",
           "read_targets", "sample", "t_quantile"]
