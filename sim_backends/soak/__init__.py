"""``cellctl sim soak``: the fault campaign (see :mod:`sim_backends.soak.runner`).

Pure parts: :mod:`~sim_backends.soak.profiles` (profiles as data),
:mod:`~sim_backends.soak.schedule` (the seeded fault plan),
:mod:`~sim_backends.soak.accounting` (figures and the fault matrix from a report).
"""

from sim_backends.soak.accounting import classify, fault_matrix, summarize
from sim_backends.soak.profiles import FAULT_KINDS, PROFILES, Profile, get_profile
from sim_backends.soak.runner import SoakOptions, run_soak
from sim_backends.soak.schedule import PlannedFault, plan_faults

__all__ = ["FAULT_KINDS", "PROFILES", "PlannedFault", "Profile", "SoakOptions", "classify", "fault_matrix",
           "get_profile", "plan_faults", "run_soak", "summarize"]
