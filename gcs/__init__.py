"""gcs: the ground station.

Owns the fleet registry and the health rules (`fleet`: one colour and one word per drone, each
meaning one thing; clock offsets from two-way TIMESYNC exchanges), the commands and what became of
them (`orders`: tiers, repeats to the drones that did not answer, accepted / rejected / executed),
the health monitor (`monitor`: each drone against its plan, separation from the telemetry, radios,
silence) and the alarm list (`alarms`), the fleet's plan evaluated at once (`plan`), the viser
dashboard over the encrypted link (`app`, its panels in `panels`: the board drawn in the page by
`dashboard.js`, the selected drone, the commands; the 3-D view in `scene`; property writes to viser
without its per-write cast in `_viser`), who may use the
dashboard (`access`: the per-run token and the Origin check every HTTP request and WebSocket
handshake must pass, and `may_command`, asked on every command), the headless `nightshow command`
(`command`: one command to some drones from a terminal, repeated until each answers), the no-fleet
show preview (`preview`), rehearsal orchestration (`rehearse`: one emulated drone process per drone,
the real link, a UTC start, drone and link faults and the faults file, the report) and the `gcs`,
`command`, `preview` and `rehearse` commands. Reads shows through `choreography.showfile` and talks
through `link`; never imports the compiler (a source is compiled by running `nightshow compile`) and
does no flight control.
"""
