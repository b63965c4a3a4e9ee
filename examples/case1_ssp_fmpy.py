"""Case I exported by `usv-cosim export`, run by FMPy alone: python case1_ssp_fmpy.py CASE1.ssp [STOP_TIME].

FMPy's simulate_ssp ignores the SSD's ParameterBindings: the values are passed as a
ParameterSet of "component.variable" names, read here from the SSP with read_ssd. FMPy sets
no String parameters (the controller's choices reach it as Enumerations, bound as Integers),
and reads the value "false" as true: Booleans are passed as bool.
"""
import sys
import numpy as np
from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssd
from fmpy.ssp.simulation import simulate_ssp

ssp, stop_time = sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 100.0
ssd = read_ssd(ssp)
parameters = [Parameter(name=f"{c.name}.{p.name}", type=p.type, value=p.value == "true" if p.type == "Boolean" else p.value)
              for c in ssd.system.elements for b in c.parameterBindings for s in b.parameterValues
              for p in s.parameters if p.type != "String"]
# FMPy ignores the SSD's DefaultExperiment too: stop time (s) and step size (s) are given here
result = simulate_ssp(ssp, stop_time=stop_time, step_size=0.1, parameter_set=ParameterSet(parameters=parameters))
# row j: the values at the end of the step that starts at time[j] (FMPy labels a row with the
# start of its step): the plant's state at time[j] + h, the controller's reference of its sample time[j]
t, x, y = result["time"], result["plant.x"], result["plant.y"]
error = np.hypot(x[:-1] - result["controller.x_ref"][1:], y[:-1] - result["controller.y_ref"][1:])
print("rms_position_error", np.sqrt(np.mean(error[t[1:] >= 20.0 - 1e-9] ** 2)), "rows", len(t),
      "finite", bool(np.all(np.isfinite(x)) and np.all(np.isfinite(y))))
