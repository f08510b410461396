# The Section 5.2 experiment: Y sweeps measured, corrected and measured again (give it after <configuration>.yaml).
# The paper: x_rel = 0, 640 mm of Y travel every 20 mm, three times in both directions. Not in the paper, chosen:
# the 4 s dwell of Section 5.1, an overrun of 5 mm before each reversal (ISO 230-2), 20 mm/s and 0.2 m/s^2.
/trajectory_generator:
  ros__parameters:
    profile: "sweep"
    dwell: 4.0
    repetitions: 3
    start_delay: 1.0
    max_velocity: 0.02
    max_acceleration: 0.2
    sweep:
      start: -0.32
      interval: 0.02
      count: 33
      overrun: 0.005
      overrun_dwell: 0.5
      x_rel: 0.0
      passes: 2

# The Y drives start at rest where the sweep starts, sweep.start - sweep.overrun with x_rel 0 (the operator brings
# the machine there before the experiment): a setpoint 0.3 m from where a drive stands would trip its
# following-error monitoring, as on the real machine.
/y1/drive_emulator:
  ros__parameters:
    initial_position: -0.325
/y2/drive_emulator:
  ros__parameters:
    initial_position: -0.325
