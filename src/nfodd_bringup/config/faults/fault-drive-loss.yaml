# Fault: from 2.8 s on no valid drive reaches the drive electronics (the controller died,
# the bus stopped). The supervisor holds the last drive, then retracts to the park height.
# The metrics follow the controller's mode (flying_height here), not the scenario's name; the
# files live in config/faults/ (not a shipped paper experiment).
/**:
  ros__parameters:
    scenario: flying-height-fault-drive-loss
    seed: 1
    duration_s: 5.0
/nfodd/plant_sim:
  ros__parameters:
    fault_drive_loss_at_s: 2.8
/nfodd/ldv_sensors:
  ros__parameters: {}
/nfodd/adaptive_modeler:
  ros__parameters: {}
/nfodd/inverse_controller:
  ros__parameters:
    harmonic_orders: 6
    mode: flying_height
    setpoint_nm: 1650.0
    identification_end_s: 2.0
    control_start_s: 2.5
