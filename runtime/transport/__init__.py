"""Running a stack's nodes as separate processes (and hosts) over Zenoh.

`wire` is the message format derived from the ports (header codec, key expressions, control
messages); `zenoh_session` configures Zenoh explicitly; `node_process` runs one node behind its
subscriptions; `coordinator` spawns the nodes and drives them tick by tick with the same
`runtime.scheduler.TickPlan` as the in-process run. It imports runtime and manifests, never client.
"""
