"""Starting the graph: `graph` is `offemma-graph` (and what the launch file calls), one child
process per node with its readiness check; `child_processes` is the stop ladder they share
with the replay. Imports the node's parameter table, never the node itself."""
