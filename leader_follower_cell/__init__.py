"""Composition of the cell: the only package that imports every node package.

The layers, bottom up:

- ``cell``: the foundation every node shares (robot model, obstacles, topic contract, CDR,
  bags, parameters, the node side of the runner's protocol); it imports no node package;
- ``follower_controller``, ``leader_sim``, ``plant_sim``: each a pure ``core/`` and its node
  shells, which import only ``cell`` and their own core (test/test_layers.py);
- ``leader_follower_cell`` (here): wires the cores together and runs them --
  :mod:`~leader_follower_cell.assembly` (a scenario's cores), :mod:`~leader_follower_cell.simulate`
  (``cell simulate``), :mod:`~leader_follower_cell.runner` (``cell run``),
  :mod:`~leader_follower_cell.report`, :mod:`~leader_follower_cell.stress`,
  :mod:`~leader_follower_cell.warmup`, :mod:`~leader_follower_cell.launch_plan` and
  :mod:`~leader_follower_cell.launch_gate` (``ros2 launch``), :mod:`~leader_follower_cell.cli`
  (the ``cell`` command; also ``python -m leader_follower_cell``).
"""
