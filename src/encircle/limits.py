"""Documented bounds of every numeric input (options, mission and scenario fields).

One place for the ranges that the command line (``encircle.cli._common``), the mission
reader (``encircle.mission``) and the scenario reader (``encircle.sim.scenario``) enforce,
so that ``--help``, the files and the docs state the same limits.  The sizes are chosen
so that the largest accepted run fits a 24 GiB, 2-core machine with room to spare:

* fleets: at most :data:`MAX_SIM_DRONES` simulated drones (the simulator's Verlet list
  keeps memory linear in N; 10 000 drones fly at >= 1x real time on one core, see
  docs/flight.md) and :data:`MAX_ALLOCATION_DRONES` in the allocation simulator (every
  broadcast reaches every drone: one run of 1000 drones took 65 s and 290 MB, 2000
  drones did not finish in 300 s);
* a simulation records at most :data:`MAX_TRAJECTORY_ROWS` trajectory rows
  (drones x duration x log rate; 14 float64 columns, about 2.2 GB at the limit) and runs
  at most :data:`MAX_SIM_STEPS` physics steps (duration / dt);
* input files are read with a size cap (:data:`MAX_INPUT_BYTES`, key files
  :data:`MAX_KEY_FILE_BYTES`).
"""

from __future__ import annotations

#: Largest input file read (missions, scenarios, CSV samples, polygons), bytes.
MAX_INPUT_BYTES = 16 * 1024 * 1024
#: Largest key file read, bytes (a key file is 130 bytes).
MAX_KEY_FILE_BYTES = 64 * 1024
#: Deepest nesting of arrays and tables in a JSON or TOML input (a GeoJSON
#: FeatureCollection of MultiPolygons needs 6): the parsers recurse once per level.
MAX_NESTING = 64

#: Simulated fleet size (``simulate``, ``bench sim``, ``targets``).
MAX_SIM_DRONES = 10_000
#: Fleet size of the allocation simulator (``allocate``).
MAX_ALLOCATION_DRONES = 1_000
#: Seeded runs of ``allocate`` and ``reproduce allocation``.
MAX_RUNS = 10_000
#: Joins, leaves or crashes of one ``allocate`` run.
MAX_FLEET_EVENTS = 100
#: Longest network partition of ``allocate`` (s).
MAX_PARTITION_S = 600.0
#: Analysis grid of ``design --samples-count``.
MAX_SAMPLES_COUNT = 1_000_000
#: Harmonics kept by ``design --harmonics``.
MAX_HARMONICS = 500_000

#: Scale of a shape (m per signature unit): a formation at most 100 km across.
MAX_SCALE_M = 50_000.0
#: Altitude of a reference point or take-off point, m above the WGS84 ellipsoid.
MIN_ALT_M = -1_000.0
MAX_ALT_M = 20_000.0
#: A rotation or tilt angle given in degrees is at most this in magnitude.
MAX_ANGLE_DEG = 36_000.0
#: A bearing of a CSV sample (degrees) is at most this in magnitude.
MAX_BEARING_DEG = 36_000.0

#: Simulated time of one run (s) and the physics time step (s).
MAX_DURATION_S = 86_400.0
MIN_DT_S = 1e-3
MAX_SIM_STEPS = 10_000_000
MAX_TRAJECTORY_ROWS = 20_000_000

#: Agent rates (Hz) and take-off height (m); the drones' control rate, the runtime's and
#: the simulator's default (``[run] control_hz``)
DEFAULT_CONTROL_HZ = 10.0
MIN_CONTROL_HZ = 10.0
MAX_CONTROL_HZ = 50.0
MIN_STATE_HZ = 5.0
MAX_STATE_HZ = 50.0
MIN_TAKEOFF_M = 1.0
MAX_TAKEOFF_M = 120.0
#: Real-process fleet: height of C above the take-off ground (m) and run time (s).
MIN_FLIGHT_HEIGHT_M = 2.0
MAX_FLIGHT_HEIGHT_M = 500.0
MAX_FLEET_DURATION_S = 3600.0
#: ``vehicle-sim --duration-s``.
MAX_VEHICLE_SIM_S = 86_400.0

#: Seeds: numpy's generators take non-negative integers (32 bits are plenty for runs).
MAX_SEED = 2**32 - 1
