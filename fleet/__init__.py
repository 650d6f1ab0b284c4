"""fleet: the Cobot Fleet command line and online processes.

OpenMP threads that spin-wait collapse torch's throughput on a busy 2-core machine (training fell
from about 0.7 M to 0.04 M samples/s in our runs); passive waiting must be chosen before torch is
imported, so it is set here, for every `fleet` command, unless the user set it.
"""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
