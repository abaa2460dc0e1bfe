"""memrl-trl: first-order meta-reinforcement learning with Moreau envelopes (MEMRL) on TorchRL.

Toghani, Perez-Salazar, Uribe, "On First-Order Meta-Reinforcement Learning with Moreau Envelopes",
arXiv 2305.12216. Folders by role: ``envs`` (tasks), ``exact`` (tabular DP), ``modules`` (policies),
``objectives`` (estimators and the Moreau loss), ``adaptation`` (inner solvers), ``meta`` (meta-algorithms).
"""

__version__ = "0.1.0"
