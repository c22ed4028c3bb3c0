"""The rig's node graph: one description, and the two ways to run it.

- :mod:`.description`: the nodes and the arguments that shape them, as data (:func:`build_graph`).
- :mod:`.parameters`: every node's parameters in one table, and the checks that no setting of a
  params file, ``set`` or ``-p`` is silently ignored (:func:`build_graph` runs them).
- :mod:`.supervisor`: the process supervisor behind ``spanmorph bringup``.
- :mod:`.launch_adapter`: the description as ``launch``/``launch_ros`` keyword arguments, for
  ``launch/rig.launch.py``.

The names most users need are re-exported here.
"""

from spanmorph_ros.graph.description import Graph, GraphError, NodeSpec, build_graph, rig_graph
from spanmorph_ros.graph.supervisor import Child, Supervisor, ros_env, write_overlay

__all__ = ["Child", "Graph", "GraphError", "NodeSpec", "Supervisor", "build_graph", "rig_graph", "ros_env",
           "write_overlay"]
