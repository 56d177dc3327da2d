"""The contingency plan: every drone's way home and way down from every abort instant, compiled and proven.

Owns the plan's construction (`plan`: windows of abort instants, route
shapes from joins, step-outs, altitude layers and ground slots), its proof
(`proof`: single departure and fleet return, in continuous time, on the
Bernstein-bounded machinery of `clearance`), and the safety-descending
column check (`descent`) with its residual-risk listing. The plan's data model
and the exact route expansion live in `choreography.showfile.plan`, which the
emulator and the ground station read.
"""
