"""gcs: the ground station.

Owns the fleet registry and health rules (`fleet`: tiles' colours, lost
drones, events, command acknowledgements and timeouts, each drone's clock
offset from two-way TIMESYNC exchanges), the viser dashboard
over the encrypted link (`app`: health tiles, 3-D view with the fleet as one
batched node, commands, clock, plots, event log), the no-fleet show preview
(`preview`), rehearsal orchestration (`rehearse`: one emulated drone process
per drone, the real link, a UTC start, drone and link faults and the faults
file, the report) and the `gcs`, `preview`
and `rehearse` commands. Reads shows through `choreography.showfile` and
talks through `link`; never imports the compiler (a source is compiled by
running `nightshow compile`) and does no flight control.
"""
