"""The onboard logs real autopilots write, written by the simulated ones (``--onboard-log DIR``):
a PX4 ULog (``DIR/vehicle<N>.ulg``) or an ArduPilot dataflash log (``DIR/vehicle<N>.bin``) per
vehicle, N its system id, so that the logs ``quadlink replay`` reads in tests come from a flight
the way real ones do.

Both are the real formats, readable by the real tools (pyulog and its ``ulog_info``; pymavlink's
DFReader and ``mavlogdump.py``), with the topics and messages real PX4 1.14 and Copter 4.x log,
their real names, types and units, cut down to the fields a flight review reads. Each is in the
autopilot's own frames (NED world, FRD body) and on the vehicle's boot clock: a record's
``timestamp`` / ``TimeUS`` [us] is the simulated time of the tick it describes, the clock the
vehicle's MAVLink ``time_boot_ms`` counts, so ``timestamp // 1000`` is the ``time_boot_ms`` of the
telemetry sent in that tick.

The state is logged at ``LOG_HZ`` on the telemetry tick grid, as the estimate the telemetry of
that tick carries (noise and all: the fleet draws each tick's noise once, whoever reads it, so
logging does not change what the telemetry sends); modes, arming, texts and parameters as they
change, on the tick they change. Every tick's records reach the operating system at the end of the
tick (the file is unbuffered), so a killed simulator leaves a log readable up to its last whole
record; ``OnboardLogs.close`` runs on every exit path through the fleet's ``close``.

The logs read the fleet's per-tick snapshots (``sitl_mock.snapshot``) and nothing else of it:
``recorder`` (``OnboardLogs``: what is logged when), ``px4`` and ``ardupilot`` (each autopilot's
topics or messages, and its log), ``records`` (a state sample, a status), ``ulog`` and
``dataflash`` (the two file formats), ``logfile`` (the output file).
"""
