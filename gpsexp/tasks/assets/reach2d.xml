<!-- reach2d: a small planar 2-link arm reaching a point. Not a paper task: a fast task for smoke
     tests, tutorials and the CI end-to-end runs (T = 50 steps at 20 Hz). -->
<mujoco model="reach2d">
  <option timestep="0.01" gravity="0 0 0" integrator="implicitfast"/>
  <default>
    <joint type="hinge" axis="0 1 0" damping="0.5" armature="0.02"/>
    <geom type="capsule" size="0.02" rgba="0.3 0.5 0.8 1" contype="0" conaffinity="0"/>
    <motor ctrllimited="true" ctrlrange="-5 5"/>
  </default>
  <worldbody>
    <light pos="0 -2 2" dir="0 1 -1"/>
    <camera name="side" pos="0.2 -2.2 0" xyaxes="1 0 0 0 0 1"/>
    <body name="upper">
      <joint name="shoulder"/>
      <geom fromto="0 0 0 0.5 0 0" mass="0.5"/>
      <body name="fore" pos="0.5 0 0">
        <joint name="elbow"/>
        <geom fromto="0 0 0 0.5 0 0" mass="0.5"/>
        <site name="tip" pos="0.5 0 0" size="0.02"/>
      </body>
    </body>
    <site name="target" pos="0.3 0 -0.6" size="0.03" rgba="0 1 0 1"/>
  </worldbody>
  <actuator>
    <motor joint="shoulder"/>
    <motor joint="elbow"/>
  </actuator>
</mujoco>
