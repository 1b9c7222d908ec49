"""The foundation of leader_follower_cell: what every node and the composition share.

Robot model, obstacles, scenarios, records and metrics (``cell.core``: pure), the topic
contract, CDR, conversions, bags, parameters and the node side of the runner's protocol
(:mod:`cell.node_params`, :mod:`cell.lockstep`, :mod:`cell.node_runtime`). It imports no node
package and nothing of the composition (``leader_follower_cell``): test/test_layers.py.
"""
