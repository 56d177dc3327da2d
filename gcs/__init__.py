"""gcs: the ground station.

Owns the fleet registry and health rules (`fleet`: tiles' colours, lost
drones, events, command acknowledgements and timeouts), the viser dashboard
over the encrypted link (`app`: health tiles, 3-D view with the fleet as one
batched node, commands, clock, plots, event log), the no-fleet show preview
(`preview`) and the `gcs` and `preview` commands. Reads shows through
`choreography.showfile` and talks through `link`; never imports the compiler
and does no flight control. Rehearsal orchestration (issue 8) is not built yet.
"""
