# lap_planner default configuration. One file for the offline CLI (`lap-planner solve --config`)
# and the ROS 2 nodes (it is a ROS 2 params file: `--ros-args --params-file default.yaml`).
# SI units everywhere; every key is required; unknown keys are rejected.
#
# Sources of the numbers:
#  [T]  the thesis (../shared/seed/thermal_lap_time_thesis.txt), section III: FGT car 1342 kg with
#       98 % EM-to-wheel efficiency, CVT car 1393 kg with 96 %, 50 MJ (abundant) / 30 MJ (scarce)
#       battery energy per lap, two identical motors.
#  [K]  J. Katz, "Race Car Aerodynamics", Bentley, 1995: closed-wheel prototypes in low-drag
#       trim have C_d*A of roughly 0.6-1.0 m^2 and lift-to-drag ratios of about 2.5-4.
#  [M]  Published ratings of high-performance IPM traction motors for motorsport: 100-200 kW
#       and 250-400 N*m per motor, 10-20 krpm, 94-97 % peak efficiency; we take 300 N*m,
#       about 110 kW at 10 krpm, and alpha_m for about 5 % loss at full power.
#  [B]  Race-grade Li-ion packs at several hundred kW lose 2-4 % at full power (alpha_b).
#  [G]  Slick racing tyres: friction about 1.5-1.8; prototypes brake at 2.5-4 g with downforce.
/**:
  ros__parameters:
    vehicle:
      mass_kg: 1342.0              # [T] car with the FGT
      drag_coefficient: 0.70       # [K]
      frontal_area_m2: 1.0         # [K] so that c_d*A = 0.7 m^2
      air_density_kgpm3: 1.2
      rolling_resistance: 0.012
      wheel_radius_m: 0.34
      final_drive_ratio: 1.0       # gamma_fd; the FGT/CVT ratio is the design variable
      downforce_area_m2: 2.5       # C_L*A [K], lift-to-drag about 3.6
      tyre_friction: 1.6           # [G]
      max_deceleration_mps2: 25.0  # [G] about 2.5 g, braking envelope of v_max
      top_speed_mps: 95.0          # cap of v_max (342 km/h)
    transmission:
      type: fgt                    # fgt | cvt
      fgt:
        efficiency: 0.98           # [T]
        gear_ratio: null           # gamma_1: null optimises it (design variable)
        gear_ratio_min: 1.0
        gear_ratio_max: 15.0
      cvt:
        efficiency: 0.96           # [T]
        extra_mass_kg: 51.0        # [T] 1393 kg CVT car
        coverage: 4.0              # c_gamma = gamma_max / gamma_min
        gear_ratio_max: null       # gamma_max: null optimises it
        gear_ratio_max_min: 1.0
        gear_ratio_max_max: 30.0
    motor:                         # per motor; two identical motors [T]
      count: 2
      max_torque_Nm: 300.0         # [M] T_max
      power_limit_c1_Nm: 10.0      # [M] P_max = c_m1*omega + c_m2: 110 kW at 10 krpm
      power_limit_c2_W: 100000.0
      max_speed_radps: 1047.0      # [M] 10000 rpm
      loss_alpha_perW: 3.5e-7      # [M] about 5 % loss at 135 kW
    battery:
      energy_budget_J: 50.0e+6     # [T] abundant; 30 MJ is the scarce case
      aux_power_W: 1000.0
      loss_alpha_perW: 1.0e-7      # [B] 3 % loss at 300 kW
    track:
      name: le_mans                # authored track name or path to a track file
      ds_m: 10.0                   # [T] 10 m grid
      curvature_smoothing_m: 15.0  # centreline curvature smoothing (CSV tracks only)
    solver:
      max_iterations: 200
      tolerance: 1.0e-8
      verbose: false
      iterative_refinement: false      # Clarabel KKT refinement: off is 1.7x faster here
      energy_weight_s_per_MJ: 1.0e-4   # tie-break: keeps loss relaxations tight
