"""Starting the graph: `graph` is `offemma-graph` (one child process per node, their logs and
their stop); `node_arguments` checks and builds what each node starts with (parameters,
`--set`, remappings, argv), `transport` the Fast DDS environment, `readiness` the wait until
every node subscribes to its image; `child_processes` is the stop ladder and ready line they
share with the replay. The launch file uses `node_arguments` and `transport`. Imports the
node's parameter table, never the node itself."""
