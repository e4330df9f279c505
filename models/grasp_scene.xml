<!--
  The grasp scene of METHOD.md section 5 (thesis section 5.2), for MJX and plain MuJoCo.

  Units: metres, kilograms, seconds, radians.  World z is up; the tray floor's top is z = 0.

  * Brick: a lego 2x4 brick, body 31.8 x 15.8 x 9.6 mm, 8 studs of 4.8 mm diameter and 1.7 mm
    height, 2.3 g.  Its body frame sits at the centre of the body box, so the centre of its
    bottom face is (0.6, 0, 0) when the body is at (0.6, 0, 0.0048); long side along world x.
    Colliders: the body box, and one box enveloping the eight studs (the MJX JAX backend has no
    cylinder-box collision; a flat pad touches a row of studs on their common tangent plane,
    which is the envelope's face) that only the check model and the use_stud_pairs option
    collide.  The eight cylinders are visual only.
  * Hand: one body carrying the virtual mount, 3 slide joints (world x, y, z) then 3 hinges
    (z, y', x'': intrinsic z-y'-x'' = extrinsic x-y-z, R = Rz(yaw) Ry(pitch) Rx(roll)).  Its
    origin is the tool centre point (TCP), midway between the two finger pads; the pads are the
    lowest 14 mm of the fingers' inner faces, so the fingertips are 7 mm below the TCP.  At zero
    orientation the fingers point down (-z) and close along world y.
  * Fingers: two slide joints (opening of each pad from the TCP, 0..0.04), coupled by a joint
    equality (q_left = q_right) and driven through a fixed tendon (length = pad distance) by a
    force-limited position actuator: the commanded gap is its set point, the finger force
    saturates at forcerange.
  * Mount actuators: stiff position servos whose control carries velocity and acceleration
    feedforward (envs/grasp_model.py computes it), with joint damping as the servo's D term.
  * Contacts: every geom has contype = conaffinity = 0; only the explicit pairs below collide
    (fingers with the brick's body and with the floor, the brick with the floor).  The palm,
    the stud envelope and the tray walls do not collide in the simulation; envs/grasp_model.py
    adds the palm and stud-envelope pairs to a separate check model used for the
    start-penetration and end-contact tests only (so a pad above the brick's body closes
    through the studs: they are not simulated).
  Every physics setting of the default configuration (envs.grasp.GraspConfig()) is written in
  this file: 4 ms steps, semi-implicit Euler with explicit joint damping (eulerdamp off),
  pyramidal friction cones, Newton with 4 iterations and 2 line-search steps; contact solref
  (-11719, -250) (direct stiffness and damping) and solimp (0.95, 0.99, 0.001); pad friction
  1.5, floor friction 0.5, frictionless finger-floor contacts; finger damping 10 N s/m
  (closing speed 0.2 m/s).
  What the builder (envs/grasp_model.py, build_models) changes: for the default config, only
  the mount servo gains, which it recomputes from the mass matrix (kp = M w^2, damping
  kv = 2 w M, w = 100 rad/s; the values below are those results rounded to 4 digits); for any
  other GraspConfig, the fields it names (options, pair solref/solimp/friction/condim, the
  finger-stud pairs when use_stud_pairs is set, gripper gains and finger damping).
  tests/test_grasp.py checks that this file compiles to the default model.
-->
<mujoco model="grasp_scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.004" integrator="Euler" cone="pyramidal" solver="Newton"
          iterations="4" ls_iterations="2" gravity="0 0 -9.81">
    <flag eulerdamp="disable"/>
  </option>

  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="1024"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.75 0.8 0.88" rgb2="0.35 0.4 0.48"
             width="256" height="256"/>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.55 0.55 0.6" rgb2="0.5 0.5 0.55"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
    <material name="wall" rgba="0.45 0.45 0.5 1"/>
    <material name="lego" rgba="0.85 0.1 0.1 1" specular="0.6" shininess="0.6"/>
    <material name="hand" rgba="0.25 0.3 0.35 1"/>
    <material name="pad" rgba="0.1 0.1 0.1 1"/>
  </asset>

  <default>
    <geom contype="0" conaffinity="0" condim="3" friction="1 0.005 0.0001"/>
    <default class="visual">
      <geom group="1" contype="0" conaffinity="0" mass="0"/>
    </default>
    <default class="collider">
      <geom group="3" rgba="0 0.6 0.2 0.3"/>
    </default>
  </default>

  <worldbody>
    <light name="key" pos="0.45 -0.35 0.6" dir="0.4 0.9 -1.2" diffuse="0.8 0.8 0.8" castshadow="true"/>
    <light name="fill" pos="0.6 0.4 0.8" dir="0 -0.4 -1" diffuse="0.4 0.4 0.4" castshadow="false"/>
    <camera name="side" pos="0.78 -0.28 0.14" xyaxes="0.8412 0.5408 0 -0.1264 0.1966 0.9723" fovy="40"/>
    <camera name="top" pos="0.6 0 0.35" xyaxes="1 0 0 0 1 0" fovy="35"/>

    <!-- tray: floor collider (plane, top at z = 0) and visual walls, inner half size 0.2 m -->
    <body name="tray" pos="0.6 0 0">
      <geom name="floor" class="collider" type="plane" size="0.2 0.2 0.01" rgba="0 0 0 0"/>
      <geom name="floor_visual" class="visual" type="box" size="0.22 0.22 0.005" pos="0 0 -0.005" material="floor"/>
      <geom name="wall_px" class="visual" type="box" size="0.01 0.22 0.02" pos="0.21 0 0.02" material="wall"/>
      <geom name="wall_nx" class="visual" type="box" size="0.01 0.22 0.02" pos="-0.21 0 0.02" material="wall"/>
      <geom name="wall_py" class="visual" type="box" size="0.2 0.01 0.02" pos="0 0.21 0.02" material="wall"/>
      <geom name="wall_ny" class="visual" type="box" size="0.2 0.01 0.02" pos="0 -0.21 0.02" material="wall"/>
    </body>

    <!-- hand on the virtual mount; parked 0.3 m above the brick in the model's default pose -->
    <body name="hand" pos="0 0 0" gravcomp="1">
      <joint name="mount_x" type="slide" axis="1 0 0" damping="248" armature="1"/>
      <joint name="mount_y" type="slide" axis="0 1 0" damping="248" armature="1"/>
      <joint name="mount_z" type="slide" axis="0 0 1" damping="248" armature="1"/>
      <joint name="mount_yaw" type="hinge" axis="0 0 1" damping="2.053" armature="0.01"/>
      <joint name="mount_pitch" type="hinge" axis="0 1 0" damping="2.094" armature="0.01"/>
      <joint name="mount_roll" type="hinge" axis="1 0 0" damping="2.137" armature="0.01"/>
      <inertial pos="0 0 0.046" mass="0.2" diaginertia="1.7e-4 3e-5 1.9e-4"/>
      <geom name="palm" class="collider" type="box" size="0.02 0.05 0.008" pos="0 0 0.046"/>
      <geom name="palm_visual" class="visual" type="box" size="0.02 0.05 0.008" pos="0 0 0.046" material="hand"/>
      <site name="tcp" pos="0 0 0" size="0.002" rgba="1 1 0 1" group="2"/>

      <body name="finger_left" gravcomp="1">
        <joint name="finger_left" type="slide" axis="0 1 0" range="0 0.04" damping="10" armature="0.03"/>
        <inertial pos="0 0.003 0.0155" mass="0.02" diaginertia="3.4e-6 3.8e-6 4.3e-7"/>
        <geom name="finger_left" class="collider" type="box" size="0.008 0.003 0.0225" pos="0 0.003 0.0155"/>
        <geom class="visual" type="box" size="0.008 0.003 0.0225" pos="0 0.003 0.0155" material="hand"/>
        <geom class="visual" type="box" size="0.008 0.0005 0.007" pos="0 0.0005 0" material="pad"/>
      </body>
      <body name="finger_right" gravcomp="1">
        <joint name="finger_right" type="slide" axis="0 -1 0" range="0 0.04" damping="10" armature="0.03"/>
        <inertial pos="0 -0.003 0.0155" mass="0.02" diaginertia="3.4e-6 3.8e-6 4.3e-7"/>
        <geom name="finger_right" class="collider" type="box" size="0.008 0.003 0.0225" pos="0 -0.003 0.0155"/>
        <geom class="visual" type="box" size="0.008 0.003 0.0225" pos="0 -0.003 0.0155" material="hand"/>
        <geom class="visual" type="box" size="0.008 0.0005 0.007" pos="0 -0.0005 0" material="pad"/>
      </body>
    </body>

    <!-- lego 2x4 brick -->
    <body name="brick" pos="0.6 0 0.0048">
      <freejoint name="brick"/>
      <inertial pos="0 0 0" mass="0.0023" diaginertia="6.551e-8 2.115e-7 2.417e-7"/>
      <geom name="brick_body" class="collider" type="box" size="0.0159 0.0079 0.0048"/>
      <geom name="brick_studs" class="collider" type="box" size="0.0144 0.0064 0.00085" pos="0 0 0.00565"/>
      <geom name="brick_body_visual" class="visual" type="box" size="0.0159 0.0079 0.0048" material="lego"/>
      <geom class="visual" type="cylinder" size="0.0024 0.00085" pos="-0.012 -0.004 0.00565" material="lego"/>
      <geom class="visual" type="cylinder" size="0.0024 0.00085" pos="-0.004 -0.004 0.00565" material="lego"/>
      <geom class="visual" type="cylinder" size="0.0024 0.00085" pos="0.004 -0.004 0.00565" material="lego"/>
      <geom class="visual" type="cylinder" size="0.0024 0.00085" pos="0.012 -0.004 0.00565" material="lego"/>
      <geom class="visual" type="cylinder" size="0.0024 0.00085" pos="-0.012 0.004 0.00565" material="lego"/>
      <geom class="visual" type="cylinder" size="0.0024 0.00085" pos="-0.004 0.004 0.00565" material="lego"/>
      <geom class="visual" type="cylinder" size="0.0024 0.00085" pos="0.004 0.004 0.00565" material="lego"/>
      <geom class="visual" type="cylinder" size="0.0024 0.00085" pos="0.012 0.004 0.00565" material="lego"/>
    </body>
  </worldbody>

  <tendon>
    <fixed name="opening">
      <joint joint="finger_left" coef="1"/>
      <joint joint="finger_right" coef="1"/>
    </fixed>
  </tendon>

  <equality>
    <joint name="finger_coupling" joint1="finger_left" joint2="finger_right" polycoef="0 1 0 0 0"/>
  </equality>

  <contact>
    <!-- solref: direct (-stiffness, -damping) = (-11719 /s^2, -250 /s), the damping of a
         critically damped 8 ms time constant (2 steps) with 3/4 of its spring; solimp:
         impedance 0.95 at the surface rising to 0.99 at 1 mm depth; friction: sliding,
         sliding, torsional, rolling x2 (pads 1.5, floor 0.5); condim 3 (pyramidal cone), 1
         (frictionless) for the fingers on the floor -->
    <pair name="left_brick" geom1="finger_left" geom2="brick_body" condim="3"
          friction="1.5 1.5 0.005 0.0001 0.0001" solref="-11719 -250" solimp="0.95 0.99 0.001 0.5 2"/>
    <pair name="right_brick" geom1="finger_right" geom2="brick_body" condim="3"
          friction="1.5 1.5 0.005 0.0001 0.0001" solref="-11719 -250" solimp="0.95 0.99 0.001 0.5 2"/>
    <pair name="brick_floor" geom1="floor" geom2="brick_body" condim="3"
          friction="0.5 0.5 0.005 0.0001 0.0001" solref="-11719 -250" solimp="0.95 0.99 0.001 0.5 2"/>
    <pair name="left_floor" geom1="floor" geom2="finger_left" condim="1"
          friction="0.5 0.5 0.005 0.0001 0.0001" solref="-11719 -250" solimp="0.95 0.99 0.001 0.5 2"/>
    <pair name="right_floor" geom1="floor" geom2="finger_right" condim="1"
          friction="0.5 0.5 0.005 0.0001 0.0001" solref="-11719 -250" solimp="0.95 0.99 0.001 0.5 2"/>
  </contact>

  <actuator>
    <position name="mount_x" joint="mount_x" kp="12400"/>
    <position name="mount_y" joint="mount_y" kp="12400"/>
    <position name="mount_z" joint="mount_z" kp="12400"/>
    <position name="mount_yaw" joint="mount_yaw" kp="102.6"/>
    <position name="mount_pitch" joint="mount_pitch" kp="104.7"/>
    <position name="mount_roll" joint="mount_roll" kp="106.8"/>
    <position name="gripper" tendon="opening" kp="2000" forcelimited="true" forcerange="-2 2"
              ctrlrange="0 0.08"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0.6 0 0.3 0 0 0 0.04 0.04 0.6 0 0.0048 1 0 0 0"
         ctrl="0.6 0 0.3 0 0 0 0.08"/>
  </keyframe>
</mujoco>
