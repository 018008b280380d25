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
#  [I]  Identified from the reference plant (section plant) by `lap-planner identify`.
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
      max_torque_Nm: 299.788       # [I] T_max, identified from the plant
      power_limit_c1_Nm: 12.7857   # [I] P_max = c_m1*omega + c_m2: 118 kW at 10 krpm
      power_limit_c2_W: 104736.0   # [I]
      max_speed_radps: 1047.0      # [M] 10000 rpm
      loss_alpha_perW: 4.86578e-07   # [I] total losses (15)
      power_pieces_c1_Nm: [136.902, 37.4043, 15.8519, 7.08346, 3.20237]  # [I] further pieces
      power_pieces_c2_W: [46868.6, 90590.7, 103332.0, 109817.0, 113314.0]  # of (13): chords of
                                   # the plant's envelope past the knee ([]: the thesis' line)
    battery:
      energy_budget_J: 50.0e+6     # [T] abundant; 30 MJ is the scarce case
      stint_budget_J: 0.0          # > 0: one budget for a race planned as a stint (race --stint
                                   # --stint-energy-mj), not refilled at the line
      aux_power_W: 1000.0
      loss_alpha_perW: 1.16879e-07   # [I] from the plant battery (21)
      soe:                         # SoE-dependent model (22)-(24), used with --thermal
        # P_oc(E_b) = min_k (a_k E_b + c_k), concave: [I] fitted to the plant's U_oc^2 / R
        poc_slope_WpJ: [0.356098, 0.0934704, 0.0619493]
        poc_intercept_W: [5510300.0, 6055780.0, 7086400.0]
    thermal:                       # one motor's six-node network, thesis II-D
      # [I] Identified from the plant (`lap-planner identify`, docs/identification): capacities
      # and conductances fitted to the plant's node temperatures, the node losses (16) fitted
      # as PSD quadratic forms to the plant's loss map. The plant's own coefficients (section
      # plant) have the sources: capacities from component masses times specific heat
      # (laminations 460, NdFeB 440, copper 385 J/(kg K)); conductances of published lumped
      # networks of water-jacket cooled motors (Boglietti et al., IEEE TIE 56(3) 2009).
      # Limits: thesis Table I. Coolant: 60 degC water-glycol.
      coolant_temperature_degC: 60.0
      capacity_JpK: {sf: 1378.59, rt: 3781.6, pm: 674.08, st: 6021.04, wd: 1651.9, ew: 523.134}
      limit_degC: {sf: 170.0, rt: 170.0, pm: 120.0, st: 170.0, wd: 200.0, ew: 200.0}
      # Thermal margins: every node is planned to its limit minus max(margin, floor).
      margin_degC: {sf: 0.5, rt: 0.5, pm: 0.5, st: 0.5, wd: 0.5, ew: 0.5}
      margin_floor_degC: 0.5
      averaged_force_fraction: 0.25  # cells averaged (Simpson) where F along vbar swings; 0: all
      conductance_WpK: {sf_rt: 30.4052, rt_pm: 40.5163, rt_st: 5.97589,
                        st_wd: 180.131, wd_ew: 10.0226, st_inf: 353.926}
      # Node losses (16), per motor, P_i = x^T Q_i x [W] over normalised features
      # w = omega_m / 1000 rad/s, p = P_m / 100 kW, t = theta_i / 100 degC:
      # sf [1, w]; rt, pm, st [1, w, p]; wd, ew [1, w, p, t]. Each Q_i must be PSD, written row
      # by row as n*n numbers (ROS 2 parameters cannot be nested lists). [I]
      losses:
        speed_grid_radps: [0.0]
        temperature_coeff_perK: {sf: 0.0, rt: 0.0, pm: 0.0, st: 0.0, wd: 0.0, ew: 0.0}
        # per knot (h, p^4): coefficients [W] >= 0 of the convex power terms h(p) =
        # sqrt(p^2 + 0.05^2) - 0.05 and p^4 beside x^T Q x (zeros: the thesis' form)
        power_terms_W: {sf: [0.0, 0.0], rt: [0.0, 0.0], pm: [0.0, 0.0], st: [0.0, 0.0],
                        wd: [0.0, 0.0], ew: [0.0, 0.0]}
        sf: [30.0937, 44.0383, 44.0383, 261.254]
        rt: [156.047, -45.451, 7.38657, -45.451, 13.9662, -8.95214, 7.38657, -8.95214, 63.9074]
        pm: [36.0361, -120.432, -2.80114, -120.432, 498.736, 3.39392, -2.80114, 3.39392, 59.0164]
        st: [624.187, -181.804, 29.5463, -181.804, 55.8647, -35.8085, 29.5463, -35.8085, 255.629]
        wd: [1353.5, -1936.58, -104.855, -504.583, -1936.58, 2784.38, 6.42426, 715.209, -104.855, 6.42426, 1534.37, 110.827, -504.583, 715.209, 110.827, 191.485]
        ew: [1410.23, -1855.3, -221.085, -264.215, -1855.3, 2525.51, -0.712227, 324.718, -221.085, -0.712227, 1453.0, 85.7567, -264.215, 324.718, 85.7567, 58.562]
    plant:                         # the time-domain reference plant (core/plant.py)
      motor:                       # IPM d-q model, per motor; magnitudes typical of
        pole_pairs: 4              # 100 kW-class IPM traction motors: 8 poles, psi_m about
        flux_linkage_Wb: 0.08      # 0.1 Wb, L_q about twice L_d
        inductance_d_H: 2.0e-4
        inductance_q_H: 4.5e-4
        max_current_A: 430.0       # peak phase current: 300 N*m by MTPA
        dc_voltage_V: 330.0        # field weakening above about 2900 rpm, 104-117 kW
        resistance_20C_Ohm: 0.0065
        copper_temperature_coeff_perK: 0.00393   # copper
        ac_factor_at_max_speed: 2.5              # skin/proximity effect of hairpins at 667 Hz
        end_winding_copper_fraction: 0.4         # end turns of a distributed winding
        stator_hysteresis_WpHz: 1.0              # Steinmetz terms at magnet flux:
        stator_eddy_WpHz2: 2.5e-3                # 1.1 kW at base speed, 0.6 kW at 10 krpm
        rotor_iron_fraction: 0.25
        magnet_eddy_WpHz2: 5.0e-4                # about 0.45 kW at 10 krpm, full current
        bearing_friction_Nm: 0.25
        windage_Ws3: 1.3e-7                      # about 150 W at 10 krpm
      thermal:                     # same network topology, the plant's own coefficients
        coolant_temperature_degC: 60.0
        capacity_JpK: {sf: 1400.0, rt: 3700.0, pm: 700.0, st: 6900.0, wd: 1500.0, ew: 500.0}
        limit_degC: {sf: 170.0, rt: 170.0, pm: 120.0, st: 170.0, wd: 200.0, ew: 200.0}
        conductance_WpK: {sf_rt: 30.0, rt_pm: 40.0, rt_st: 6.5, st_wd: 180.0, wd_ew: 10.0,
                          st_inf: 350.0}
      coolant_convection_coeff_perK: 0.0   # k_st,inf * (1 + c (theta_st - theta_inf))
      # the plant's own node losses scaled (model error the identification never saw)
      loss_scale: {sf: 1.0, rt: 1.0, pm: 1.0, st: 1.0, wd: 1.0, ew: 1.0}
      battery:
        capacity_J: 50.0e+6
        cells_in_series: 192       # 576-806 V pack
        cell_ocv_V: [3.0, 3.45, 3.55, 3.62, 3.68, 3.74, 3.82, 3.9, 3.98, 4.08, 4.2]
        internal_resistance_Ohm: 0.06   # P_oc = U_oc^2 / R: 5.5 MW empty, 10.8 MW full
    track:
      name: le_mans                # authored track name or path to a track file
      ds_m: 10.0                   # [T] 10 m grid
      curvature_smoothing_m: 15.0  # centreline curvature smoothing (CSV tracks only)
    algorithm:                     # Algorithm 1 (thesis II-F)
      tolerance_mps: 1.0e-3        # eps_v on max |v - vbar|
      tolerance_degC: 0.05         # on max |theta - thetabar| (temperature-dependent losses)
      tolerance_loss_fraction: 1.0e-3  # on a loss table's reading at gamma_bar vs the plan's ratio
      max_iterations: 12
      anderson_memory: 2           # Anderson acceleration; 0 = the thesis' plain vbar <- v
    solver:
      max_iterations: 200
      tolerance: 1.0e-8
      verbose: false
      iterative_refinement: false      # Clarabel KKT refinement: off is 1.7x faster here
      energy_weight_s_per_MJ: 1.0e-3   # tie-break: keeps loss relaxations tight
      loss_weight_s_per_MJ: 1.0e-3     # tie-break: keeps node losses (16) tight
      nlp_max_iterations: 500          # IPOPT iteration limit for Problem 1 (--nlp)
    planner:                       # the online planner node (receding-horizon Algorithm 1)
      setpoint_rate_hz: 50.0
      diagnostics_rate_hz: 2.0
      ds_m: 10.0                   # online grid: the track's (30 m: laps 0.2-0.6 % slower, README)
      horizon_m: 0.0               # 0 = one lap ahead, ending in the long-run condition
      near_m: 1500.0               # the first 1.5 km of the horizon on ds_m ...
      far_ds_m: 90.0               # ... the rest on 90 m cells (0 = ds_m throughout)
      replan_period_s: 1.0         # least (ROS) time between replan starts
      replan_iterations: 1         # Problem 3 solves per replan, warm-started from the last plan
      input_timeout_s: 0.5         # older inputs are stale: fallback plan
      plan_timeout_s: 30.0         # an older plan is replaced by the reference plan
      position_jump_m: 30.0        # backwards steps larger than this (not a lap) are faults
      relocalise_after_s: 1.0      # a jumped position that persists this long is accepted
      safe_speed_fraction: 0.6     # target speed / v_max until the first plan exists
      estimate_losses: true        # EKF: a loss scale per node, learnt online, used by replans
      estimator_scale_noise_per_s: 2.0e-5   # random walk of the scales (variance per s)
      estimator_gate_sigma: 5.0    # a temperature this many sd from the filter is a spike
      thermal_derate: true         # motor protection: less force as a node nears its limit
      derate_lookahead_s: 0.3      # ... judged on the temperature this far ahead at its rate of rise
      vmax_hold_s: 0.25            # > 0: drive held to what keeps v_max(s) within this [s] of it
      stint_laps: 0                # > 0: the race as a stint of this many laps (lap-planner race --stint)
      stint_reserve_fraction: 0.015  # of battery.stint_budget_J, kept back until the flag
      start_speed_mps: 40.0        # the race's (rolling) start: the first stint plan's state
    simulator:                     # the simulator node (reference plant in time)
      step_s: 0.01
      real_time_factor: 5.0        # 1 = real time, 0 = as fast as possible
      lockstep: false              # deterministic: advance only on a fresh setpoint
      laps: 0                      # 0 = run until stopped
      start_speed_mps: 40.0        # rolling start at the line
      start_temperature_rise_K: 0.0   # motor nodes start this far above the coolant (0: cold)
      clock_rate_hz: 100.0
      position_rate_hz: 50.0
      temperature_rate_hz: 10.0
      battery_rate_hz: 10.0
      noise_seed: 0
      position_noise_m: 0.0
      speed_noise_mps: 0.0
      temperature_noise_degC: 0.0
      setpoint_timeout_s: 0.5      # simulated s without a setpoint, then the safe driver
      fallback_speed_fraction: 0.6
      fallback_torque_fraction: 0.5
