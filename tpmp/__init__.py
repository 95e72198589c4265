"""tpmp: communication-topology-preserving motion planning for UAV swarms.

This package holds only the ``tpmp`` command line; the work lives in the
``planner``, ``agent``, ``sitl_mock``, ``gcs`` and ``experiments`` packages.
"""

__version__ = "0.1.0"
