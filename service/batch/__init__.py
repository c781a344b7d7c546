"""The sweep's fast engine, controller side: the control laws and the control loop over arrays of cells.

``controllers``: EKF-SNPID, PID and PID-AW for N cells x 3 axes; ``loop``: the
``ControlLoop`` tick for N cells fed by the plant's schedule. The plant side is
``snpid.plant_sim.batch``; ``snpid.cli.batch`` composes the two (as
``snpid.cli.harness`` composes the scalar objects). The scalar classes are the
readable oracle of every vectorised law here, and their equality is tested.
"""

from snpid.service.batch.controllers import BATCH_CONTROLLERS, BatchController, BatchEkfSnpid, BatchPid, BatchPidAw, build_cells, make_batch_controller
from snpid.service.batch.loop import BatchLoop, LoopSchedule, loop_schedule

__all__ = ["BATCH_CONTROLLERS", "BatchController", "BatchEkfSnpid", "BatchLoop", "BatchPid", "BatchPidAw", "LoopSchedule", "build_cells", "loop_schedule", "make_batch_controller"]
