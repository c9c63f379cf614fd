"""Generic reinforcement-learning machinery that inverse constrained RL is built on.

PPO-Lagrangian (``ppo_lagrangian``) and its multiplier (``lagrange``), the policy and value networks
(``policy``), Q critics (``critics``), the one episode loop and its summary (``rollout``, ``evaluate``), what a
cost of a transition reads (``transition``), model files with their cards (``artifacts``) and progress bars
(``progress``).  Nothing here knows of ICRL: this package imports no module of :mod:`icrl` outside it
(``tests/test_import_direction.py``).
"""
