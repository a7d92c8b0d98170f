# yaml-language-server: $schema=../twin/schemas/rig.schema.json
# Rig config of the real backend (python -m twin rig configs/rig.example.yaml ...; launch_scripts/rig.sh).
# Copy it, set the addresses and SNs of your rig. Unknown keys are an error naming the key.
# Units are in the key names: m, m/s, m/s^2, N, s; poses and the workspace in the robot base frame.

robot_ip: 192.168.1.10        # UR5e controller: RTDE (30004) through ur_rtde; the arm must be in Remote Control
rtde:
  frequency_hz: 500           # RTDE rate (e-Series 500 Hz); -1 = the controller's default

gripper:                      # Robotiq 2F-85 through the URCap socket server on the controller
  host: null                  # null = robot_ip
  port: 63352
  timeout_s: 0.2              # connect and every reply; a gripper silent this long is lost (the arm stops)
  activate_timeout_s: 10.0    # reset + activate at start when STA != 3 (the fingers open and close once)

tactile:                      # two Tac3D sensors; each core runs `Tac3D -c <cfg> -i <this PC> -p <port>`
  source: builtin             # builtin (our receiver) | vendor (PyTac3D, pip install 'gentle-grasp[hardware]')
  bind_ip: 0.0.0.0            # local address the receivers bind
  zero_on_start: true         # $C to each sensor at activation: NOTHING MAY TOUCH THE PADS THEN
  first_frame_timeout_s: 3.0  # activation refuses, naming the SN and port, if a sensor sends nothing
  frame_timeout_s: 0.1        # read() waits at most this for the next frame, never past a watchdog deadline
  sensors:                    # quote SNs: 0001 would be a number
    - {SN: "AD2-0065L", port: 9988, side: left}
    - {SN: "AD2-0066R", port: 9989, side: right}

limits:
  max_speed_m_s: 0.25         # moveL/servoL speed and speedL linear speed are clamped to this
  max_acc_m_s2: 1.2           # accelerations are clamped to this
  force_cap_n: 40.0           # the gripper's FOR register is clamped to this force (20-235 N on 0-255)
  max_gripper_step_counts: 20 # POS changes by at most this per control tick (0.37 mm a count)
  max_servo_step_m: 0.01      # a servoL target farther than this from the actual TCP is refused
  max_angular_speed_rad_s: 1.0  # speedL's angular speed is scaled to this
  max_speed_time_s: 0.5       # speedL runs at most this long per command
  workspace:                  # TCP targets outside this box are refused (and counted)
    x_m: [0.2, 0.8]
    y_m: [-0.5, 0.5]
    z_m: [0.0, 0.6]
  orientation:                # targets whose tool axis leaves this cone are refused (a turn about the axis is free)
    nominal_rotvec: [3.14159265, 0.0, 0.0]   # the tool's nominal orientation (UR rotation vector): axis straight down
    max_tilt_deg: 30.0

watchdog:
  stale_frame_s: 0.2          # no fresh frame from a sensor for 0.2 s (6 frames): freeze the gripper (no new POS)
  arm_stop_after_s: 0.5       # still none after 0.5 s: stop the arm; both resume once no interlock reason is left
  stop_acc_m_s2: 2.0          # deceleration of every safety stop (watchdog, gripper fault or loss)

confirm_motion: false         # must be true (or pass --i-understand-the-robot-will-move) for the rig to move
dry_run: false                # true: connect and read everything, never write (no $C, no activation, no motion,
                              # no control script: the arm is read through ur_rtde's receive interface alone)
mirror: false                 # true: a twin shadows the real arm and gripper (the dashboard's 3D view)
