<!--
  Planar three-link swimmer (paper Appendix B, "Swimming"), written for this project.

  3 capsule links, 1 m long, radius 0.1 m, body density 1000 kg/m^3 (35.6 kg each, neutrally
  buoyant), in a fluid of density 1000 kg/m^3 (quadratic drag) and viscosity 0.1 Pa s (linear drag),
  using MuJoCo's inertia-box fluid model: each link feels drag on the faces of its equivalent
  inertia box, which is anisotropic (about 5x more drag sideways than lengthwise), so undulation
  propels it.

  5 DoF, nq = nv = 5, state = (qpos, qvel), 10 dims:
    0 rootx (slide, world x)  1 rooty (slide, world y)  2 rootz (hinge, heading)
    3 head_joint (hinge)      4 tail_joint (hinge)
  The root frame is the centre of the middle link (close to the centre of mass), so qvel[0] is
  a steady forward velocity; a root at the head tip would oscillate strongly with the gait and make
  the velocity cost 1/2 (v_x - 2)^2 barely reward swimming.
  The head points along +x: forward motion is +x.

  Actions: 2 motors (head_joint, tail_joint), gear 1, so u is the joint torque in N m;
  ctrlrange +-150 N m (a safety clamp; the cost-optimal sinusoidal gait under wu = 2e-5 uses about
  100 N m, see tests/test_task_swimmer.py and the task report).
  Joint range +-100 deg (the links cannot fold onto each other; the limits have the default soft
  constraint solref).

  Physics: timestep 0.01 s, implicitfast integrator (supports mjd_transitionFD; fluid drag is
  integrated implicitly), control at 20 Hz = 5 physics steps; gravity off (the swimmer lives in
  the horizontal plane); contacts disabled. The floor is visual only.
-->
<mujoco model="swimmer3">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.01" integrator="implicitfast" density="1000" viscosity="0.1" gravity="0 0 0">
    <flag contact="disable"/>
  </option>

  <visual>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.15 0.25 0.35" rgb2="0.2 0.3 0.4"
             width="256" height="256" mark="edge" markrgb="0.6 0.7 0.8"/>
    <material name="grid" texture="grid" texrepeat="40 40" texuniform="false"/>
    <material name="body" rgba="0.9 0.6 0.2 1"/>
    <material name="head" rgba="0.9 0.3 0.2 1"/>
  </asset>

  <default>
    <geom type="capsule" size="0.1" density="1000" material="body" contype="0" conaffinity="0"/>
    <joint type="hinge" axis="0 0 1" range="-100 100"/>
    <motor gear="1" ctrlrange="-150 150"/>
  </default>

  <worldbody>
    <geom name="floor" type="plane" size="40 40 0.1" pos="0 0 -0.3" material="grid"/>
    <camera name="fixed" pos="4 0 14" xyaxes="1 0 0 0 1 0" fovy="60"/>
    <body name="mid">
      <joint name="rootx" type="slide" axis="1 0 0" limited="false"/>
      <joint name="rooty" type="slide" axis="0 1 0" limited="false"/>
      <joint name="rootz" type="hinge" axis="0 0 1" limited="false"/>
      <camera name="track" mode="trackcom" pos="0 0 6" xyaxes="1 0 0 0 1 0" fovy="60"/>
      <geom name="mid" fromto="0.5 0 0 -0.5 0 0"/>
      <site name="root" pos="0 0 0" size="0.05" rgba="0.2 0.2 0.9 1"/>
      <body name="head" pos="0.5 0 0">
        <joint name="head_joint"/>
        <geom name="head" fromto="0 0 0 1 0 0" material="head"/>
        <site name="nose" pos="1.1 0 0" size="0.05" rgba="0.2 0.9 0.2 1"/>
      </body>
      <body name="tail" pos="-0.5 0 0">
        <joint name="tail_joint"/>
        <geom name="tail" fromto="0 0 0 -1 0 0"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="head_motor" joint="head_joint"/>
    <motor name="tail_motor" joint="tail_joint"/>
  </actuator>
</mujoco>
