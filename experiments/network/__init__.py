"""§7.4 in ns-3: static routing over Ẽ against OLSR and AODV, on tpmp's own motion plans.

``tpmp experiment network`` is :func:`run`; the ns-3 bindings (the optional
``tpmp[ns3]`` extra) are imported only inside the simulation workers.
"""

from experiments.network.experiment import add_arguments, run

__all__ = ["add_arguments", "run"]
