"""Paper Case I with plain fmpy (no usv-cosim import): python case1_fmpy.py [FMU_DIR]."""
import sys
import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

def load(path, name, params):
    md = read_model_description(path)
    refs = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), instanceName=name,
                    modelIdentifier=md.coSimulation.modelIdentifier)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    items = {v.name: {i.name: int(i.value) for i in v.declaredType.items} for v in md.modelVariables
             if v.type == "Enumeration"}  # the choices (method, trajectory_kind): {item name: value}
    for key, value in params.items():  # a choice is set as the Integer of its item
        if key in items: fmu.setInteger([refs[key]], [items[key][value]])
        else: (fmu.setString if isinstance(value, str) else fmu.setReal)([refs[key]], [value])
    fmu.exitInitializationMode()
    return fmu, lambda names: [refs[n] for n in names]

fmus = sys.argv[1] if len(sys.argv) > 1 else "build/fmus"
ctrl, cref = load(f"{fmus}/USVController.fmu", "controller", dict(
    method="proposed", trajectory_kind="line", trajectory_speed=0.6, trajectory_slope=0.3, trajectory_offset=4.0))
plant, pref = load(f"{fmus}/USVPlant.fmu", "plant", dict(x0=-1.0, **{
    f"dist_{a}_{k}": v for a, b in (("u", 5.0), ("v", 1.0), ("r", 5.0))
    for k, v in (("bias", b), ("amp", b), ("omega", 0.2))}))
state, command, reference = pref("x y psi u v r".split()), cref(["tau_u", "tau_r"]), cref(["x_ref", "y_ref"])
h, errors = 0.1, []
for k in range(1000):                      # Gauss-Seidel: controller samples the plant at t, then the plant steps
    ctrl.setReal(cref("x y psi u v r".split()), plant.getReal(state))
    ctrl.doStep(k * h, h)
    plant.setReal(pref(["tau_u", "tau_r"]), ctrl.getReal(command))
    x, y = plant.getReal(state)[:2]         # the plant at t_k, the reference the controller tracked at t_k
    plant.doStep(k * h, h)
    if k * h >= 20.0 - 1e-9:
        errors.append(np.hypot(*(np.array([x, y]) - ctrl.getReal(reference))))
print(f"rms_position_error {np.sqrt(np.mean(np.square(errors))):.12g} m")
