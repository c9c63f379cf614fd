"""saferl-certify: attacks on and certificates of safe-RL policies under observation perturbations.

The package is the mathematics: the learned closed loop, bound propagation, certificates and certifiers, the
lemmas, Lipschitz estimation and the bridge to the real env.  The command-line application (``certify --help``),
its report builders, pipeline stages, input checks, plots, policy import and model store are the sub-package
:mod:`certify.app`, which the mathematics never imports (``docs/architecture.md``).  Below are the Python entry
points of the closed-loop certificate (``docs/certificates.md``); models are read with
:func:`certify.app.store.load_role`.
"""

import os

# Torch's OpenMP threads otherwise spin while they wait for each other: with another process runnable on a
# 2-core machine, a 2-thread propagation then took 3x (up to 6.5x) as long as a 1-thread one; passive waiting
# removes that (docs/certificates.md, "What it costs").  Only effective if torch is not imported yet, and a
# user's own setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from certify.bridge import initial_states  # noqa: E402
from certify.certificate import CertificateConfig, LoopCertificate, certify_loop, eps_found, eps_star  # noqa: E402
from certify.certifier import (Certifier, LemmaCertifier, PropagationCertifier, TrivialCertifier,  # noqa: E402
                               lipschitz_certifiers)
from certify.closed_loop import ClosedLoop  # noqa: E402
from certify.threat import Threat  # noqa: E402

__all__ = ["CertificateConfig", "Certifier", "ClosedLoop", "LemmaCertifier", "LoopCertificate",
           "PropagationCertifier", "Threat", "TrivialCertifier", "certify_loop", "eps_found", "eps_star",
           "initial_states", "lipschitz_certifiers"]
