"""onboard: the emulated autopilot of one drone.

Will own the vehicle model, sensors, estimator, controller, flight state
machine, failsafes, geofence, pre-flight checks, battery, LEDs and flight log.
Empty for now: the emulator is not built yet.
"""
