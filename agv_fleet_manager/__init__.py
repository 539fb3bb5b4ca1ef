"""agv_fleet_manager: collision-free AGV route selection by QUBO/ILP (Ohzeki et al. 2019)."""

__version__ = "0.1.0"
