<!--
  2D peg insertion (paper Appendix B, Section 5.1/5.2). Written for gpsexp.

  A planar 3-link arm moving in the x-z plane (3 hinges about y; state = 3 angles + 3 velocities,
  3 torque motors). Link lengths 0.6, 0.6; the third link IS the peg, 0.5 long from the wrist axis
  to the tip (capsule radius 0.02; its round end acts as a chamfer).
  The slot lives in body "hole" (moved per condition via body_pos): two floor boxes (top at
  z = -0.35 in world at the default hole pose) with a gap of 0.044 = peg diameter 0.04 + 4 mm total
  clearance (2 mm per side), 0.15 deep, over a bottom plate. Site "target" is the slot bottom centre,
  i.e. where site "tip" sits at full insertion.
  Gravity is off: the arm is gravity compensated, as the reference's PR2 arm model (gravity 0).
  Only the arm (contype 2) collides with the slot geoms (contype 1); no self collisions.
-->
<mujoco model="peg2d">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" gravity="0 0 0" iterations="50"
          cone="pyramidal"/>
  <visual>
    <global offwidth="800" offheight="600"/>
  </visual>

  <default>
    <joint type="hinge" axis="0 1 0" damping="1" armature="0.04"/>
    <geom condim="3" friction="0.5 0.005 0.0001" density="1000"/>
    <motor gear="1" ctrllimited="true"/>
    <default class="arm">
      <geom contype="2" conaffinity="1" rgba="0.35 0.45 0.75 1"/>
    </default>
    <default class="slot">
      <geom type="box" contype="1" conaffinity="2" rgba="0.55 0.55 0.55 1"
            solref="0.01 1" solimp="0.99 0.999 0.001"/>
    </default>
  </default>

  <worldbody>
    <light pos="0.6 -2 2" dir="0 1 -1" diffuse="0.8 0.8 0.8"/>
    <camera name="side" pos="0.55 -3.2 -0.05" xyaxes="1 0 0 0 0 1" fovy="45"/>
    <geom name="base" type="cylinder" pos="0 0 0" quat="0.7071068 0.7071068 0 0" size="0.06 0.04"
          contype="0" conaffinity="0" rgba="0.2 0.2 0.2 1"/>

    <body name="link1" pos="0 0 0">
      <joint name="shoulder"/>
      <geom name="link1" class="arm" type="capsule" fromto="0 0 0 0.6 0 0" size="0.03"/>
      <body name="link2" pos="0.6 0 0">
        <joint name="elbow"/>
        <geom name="link2" class="arm" type="capsule" fromto="0 0 0 0.6 0 0" size="0.03"/>
        <body name="peg" pos="0.6 0 0">
          <joint name="wrist"/>
          <geom name="peg" class="arm" type="capsule" fromto="0 0 0 0.48 0 0" size="0.02"
                rgba="0.95 0.55 0.15 1" solref="0.01 1" solimp="0.99 0.999 0.001"/>
          <site name="tip" pos="0.5 0 0" size="0.01" rgba="1 0 0 1"/>
        </body>
      </body>
    </body>

    <!-- slot: gap half-width 0.022 (x), floor top z = -0.35, bottom plate top z = -0.50 -->
    <body name="hole" pos="0.8 0 0">
      <geom name="floor_left" class="slot" pos="-0.761 0 -0.425" size="0.739 0.1 0.075"/>
      <geom name="floor_right" class="slot" pos="0.761 0 -0.425" size="0.739 0.1 0.075"/>
      <geom name="slot_bottom" class="slot" pos="0 0 -0.55" size="1.5 0.1 0.05"
            rgba="0.4 0.4 0.4 1"/>
      <site name="target" pos="0 0 -0.5" size="0.012" rgba="0.1 0.9 0.1 1"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="shoulder" joint="shoulder" ctrlrange="-20 20"/>
    <motor name="elbow" joint="elbow" ctrlrange="-15 15"/>
    <motor name="wrist" joint="wrist" ctrlrange="-10 10"/>
  </actuator>
</mujoco>
