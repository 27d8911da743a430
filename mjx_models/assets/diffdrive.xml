<!-- diffdrive: a TurtleBot3-like two-wheeled differential-drive robot on a floor, with optional
     obstacles (mocap bodies, placed at reset). Units: m, kg, s, rad.
     Collision bits: floor, wheels, casters collide through bit 1; the bumper (contype 2) hits obstacles (conaffinity 2) only, and obstacles never hit each other.
     Python str.format fills the braced fields from the config. -->
<mujoco model="diffdrive">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast"/>
  <default>
    <geom contype="0" conaffinity="0" density="0"/>
  </default>
  <worldbody>
    <camera name="overview" pos="1.0 -1.0 0.8" mode="targetbody" target="chassis"/>
    <light pos="0 0 4" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="{arena} {arena} 0.1" contype="1" conaffinity="1" rgba="0.8 0.8 0.8 1"/>
    <body name="chassis" pos="0 0 {wheel_r}">
      <freejoint name="root"/>
      <inertial pos="0 0 0.03" mass="{chassis_mass}" diaginertia="0.004 0.004 0.005"/>
      <geom type="cylinder" size="{body_r} 0.04" pos="0 0 0.05" rgba="0.2 0.2 0.25 1"/>
      <geom type="box" size="0.02 0.02 0.01" pos="{body_r} 0 0.09" rgba="1 0.8 0 1"/>
      <geom name="bumper" type="sphere" size="{body_r}" pos="0 0 {bumper_z}" contype="2" conaffinity="0" rgba="0 0 0 0"/>
      <geom name="caster_front" type="sphere" size="0.01" pos="0.07 0 -{caster_z}" contype="1" conaffinity="1" condim="1" priority="1"/>
      <geom name="caster_back" type="sphere" size="0.01" pos="-0.07 0 -{caster_z}" contype="1" conaffinity="1" condim="1" priority="1"/>
      <site name="base" pos="0 0 0"/>
      <body name="left_wheel" pos="0 {half_track} 0">
        <joint name="left_wheel" axis="0 1 0" armature="0.002" damping="0.001"/>
        <inertial pos="0 0 0" mass="0.05" diaginertia="2e-5 3e-5 2e-5"/>
        <geom type="sphere" size="{wheel_r}" contype="1" conaffinity="1" friction="1 0.01 0.001" rgba="0.1 0.1 0.1 1"/>
      </body>
      <body name="right_wheel" pos="0 -{half_track} 0">
        <joint name="right_wheel" axis="0 1 0" armature="0.002" damping="0.001"/>
        <inertial pos="0 0 0" mass="0.05" diaginertia="2e-5 3e-5 2e-5"/>
        <geom type="sphere" size="{wheel_r}" contype="1" conaffinity="1" friction="1 0.01 0.001" rgba="0.1 0.1 0.1 1"/>
      </body>
    </body>
    <body name="target" mocap="true" pos="1 0 0.01">
      <geom type="cylinder" size="0.05 0.005" rgba="0.1 0.8 0.1 0.7"/>
    </body>
{obstacles}
  </worldbody>
  <actuator>
    <velocity name="left_wheel" joint="left_wheel" kv="{kv}" forcerange="-{max_torque} {max_torque}"/>
    <velocity name="right_wheel" joint="right_wheel" kv="{kv}" forcerange="-{max_torque} {max_torque}"/>
  </actuator>
  <sensor>
    <framepos name="position" objtype="site" objname="base"/>
    <framequat name="orientation" objtype="site" objname="base"/>
    <velocimeter name="velocity" site="base"/>
    <gyro name="gyro" site="base"/>
    <jointvel name="left_wheel_velocity" joint="left_wheel"/>
    <jointvel name="right_wheel_velocity" joint="right_wheel"/>
  </sensor>
</mujoco>
