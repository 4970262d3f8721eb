"""How a stack's nodes run: the transports, found by name in the entry-point group `agentpkg.transports`.

`base` has the protocols every transport implements (`Transport`, `Clock`) and the registry
(`TransportInfo`, `get`, `check_supported`); `clock` the run's clocks. Two transports ship:
`inprocess` (the scheduler, `runtime.scheduler`) and `zenoh` (`zenoh_transport`): one process per
node over Zenoh, where `coordinator` drives the nodes through `supervisor` (the processes),
`control_link` (the session), `watchdog`, `node_logs` and `rounds` (the episodes, with the same
`runtime.scheduler.TickPlan` as in-process); `node_process` runs one node, `wire` and `control`
are the bytes, `zenoh_session` the configuration. It imports runtime and manifests, never client.
"""
