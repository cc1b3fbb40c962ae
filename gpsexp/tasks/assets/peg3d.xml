<!--
  3D peg insertion (paper Appendix B, Section 5.1/5.2). Written for gpsexp.

  A 6-joint arm (state = 6 angles + 6 velocities, 6 torque motors): shoulder pan (z), lift (y) and
  upper-arm roll (x) at the origin, elbow flex (y), and a 2-DoF wrist: roll (x, about the forearm
  axis) then flex (y), so the wrist can point the peg in any direction. Upper arm and forearm are
  0.5 long; the peg is rigid on the hand, 0.5 long from the wrist axes to the tip (capsule radius
  0.02; its round end acts as a chamfer).
  Body "hole" (moved per condition via body_pos) holds a table whose top is at z = -0.40 (default
  pose) with a square hole of side 0.044 = peg diameter 0.04 + 4 mm total clearance (2 mm per side),
  0.15 deep, down to a bottom plate. Site "target" is the hole bottom centre, where site "tip" sits
  at full insertion.
  Gravity is off: the arm is gravity compensated, as the reference's PR2 arm model (gravity 0).
  Only the arm (contype 2) collides with the table geoms (contype 1); no self collisions.
-->
<mujoco model="peg3d">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" gravity="0 0 0" iterations="50"
          cone="pyramidal"/>
  <visual>
    <global offwidth="800" offheight="600"/>
  </visual>

  <default>
    <joint type="hinge" damping="1" armature="0.04"/>
    <geom condim="3" friction="0.5 0.005 0.0001" density="1000"/>
    <motor gear="1" ctrllimited="true"/>
    <default class="arm">
      <geom contype="2" conaffinity="1" rgba="0.35 0.45 0.75 1"/>
    </default>
    <default class="table">
      <geom type="box" contype="1" conaffinity="2" rgba="0.55 0.55 0.55 1"
            solref="0.01 1" solimp="0.99 0.999 0.001"/>
    </default>
  </default>

  <worldbody>
    <light pos="0.5 -1.5 2.5" dir="0 0.5 -1" diffuse="0.8 0.8 0.8"/>
    <camera name="oblique" mode="targetbody" target="hole" pos="1.75 -1.55 0.55" fovy="45"/>
    <geom name="pedestal" type="cylinder" fromto="0 0 -0.4 0 0 -0.05" size="0.06"
          contype="0" conaffinity="0" rgba="0.2 0.2 0.2 1"/>

    <body name="upper_arm" pos="0 0 0">
      <joint name="shoulder_pan" axis="0 0 1"/>
      <joint name="shoulder_lift" axis="0 1 0"/>
      <joint name="upper_arm_roll" axis="1 0 0"/>
      <geom name="upper_arm" class="arm" type="capsule" fromto="0 0 0 0.5 0 0" size="0.035"/>
      <body name="forearm" pos="0.5 0 0">
        <joint name="elbow_flex" axis="0 1 0"/>
        <geom name="forearm" class="arm" type="capsule" fromto="0 0 0 0.5 0 0" size="0.03"/>
        <body name="peg" pos="0.5 0 0">
          <joint name="wrist_roll" axis="1 0 0"/>
          <joint name="wrist_flex" axis="0 1 0"/>
          <geom name="peg" class="arm" type="capsule" fromto="0 0 0 0.48 0 0" size="0.02"
                rgba="0.95 0.55 0.15 1" solref="0.01 1" solimp="0.99 0.999 0.001"/>
          <site name="tip" pos="0.5 0 0" size="0.01" rgba="1 0 0 1"/>
        </body>
      </body>
    </body>

    <!-- table with a square hole: half-side 0.022, top z = -0.40, bottom plate top z = -0.55 -->
    <body name="hole" pos="0.6 0 0">
      <geom name="table_px" class="table" pos="0.511 0 -0.475" size="0.489 1.0 0.075"/>
      <geom name="table_nx" class="table" pos="-0.511 0 -0.475" size="0.489 1.0 0.075"/>
      <geom name="table_py" class="table" pos="0 0.511 -0.475" size="0.022 0.489 0.075"/>
      <geom name="table_ny" class="table" pos="0 -0.511 -0.475" size="0.022 0.489 0.075"/>
      <geom name="hole_bottom" class="table" pos="0 0 -0.6" size="1.0 1.0 0.05"
            rgba="0.4 0.4 0.4 1"/>
      <site name="target" pos="0 0 -0.55" size="0.012" rgba="0.1 0.9 0.1 1"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="shoulder_pan" joint="shoulder_pan" ctrlrange="-20 20"/>
    <motor name="shoulder_lift" joint="shoulder_lift" ctrlrange="-20 20"/>
    <motor name="upper_arm_roll" joint="upper_arm_roll" ctrlrange="-15 15"/>
    <motor name="elbow_flex" joint="elbow_flex" ctrlrange="-15 15"/>
    <motor name="wrist_roll" joint="wrist_roll" ctrlrange="-10 10"/>
    <motor name="wrist_flex" joint="wrist_flex" ctrlrange="-10 10"/>
  </actuator>
</mujoco>
