<!-- laparoscope: a laparoscope arm pivoting about a remote centre of motion (the trocar).
     Roll (about x) and pitch (about y) through the RCM, then insertion along the shaft.
     The holder is gravity-balanced (gravcomp), as laparoscope holders are.
     Units: m, kg, s, rad. -->
<mujoco model="laparoscope">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" density="0"/>
    <joint armature="0.05" damping="0.5"/>
  </default>
  <worldbody>
    <camera name="overview" pos="0.7 -0.7 0.6" mode="targetbody" target="gimbal"/>
    <light pos="0.5 -1 1.5" dir="-0.3 0.6 -1"/>
    <geom name="abdomen" type="ellipsoid" size="0.3 0.2 0.12" pos="0 0 0.1" rgba="0.95 0.7 0.65 0.25"/>
    <site name="rcm" pos="0 0 0.22" size="0.008" rgba="1 0 0 1"/>
    <body name="gimbal" pos="0 0 0.22" gravcomp="1">
      <joint name="roll" axis="1 0 0" range="-45 45"/>
      <joint name="pitch" axis="0 1 0" range="-45 45"/>
      <inertial pos="0 0 0.1" mass="1.0" diaginertia="0.01 0.01 0.002"/>
      <geom type="box" size="0.03 0.03 0.05" pos="0 0 0.3" rgba="0.3 0.3 0.35 1"/>
      <body name="shaft" gravcomp="1">
        <joint name="insertion" type="slide" axis="0 0 -1" range="0 0.15" armature="0.5" damping="5"/>
        <inertial pos="0 0 0.1" mass="0.5" diaginertia="0.01 0.01 0.0001"/>
        <geom type="capsule" fromto="0 0 0.3 0 0 -{tip_offset}" size="0.005" rgba="0.7 0.7 0.75 1"/>
        <site name="tip" pos="0 0 -{tip_offset}" size="0.008" rgba="0 0.8 0 1"/>
        <camera name="scope" pos="0 0 -{tip_offset}" xyaxes="1 0 0 0 -1 0" fovy="70"/>
      </body>
    </body>
    <body name="target" mocap="true" pos="0 0 0.1">
      <geom type="sphere" size="0.015" rgba="1 0.2 0.2 0.6"/>
      <site name="target" size="0.005"/>
    </body>
  </worldbody>
  <actuator>
    <velocity name="roll" joint="roll" kv="{kv_rot}" forcerange="-200 200"/>
    <velocity name="pitch" joint="pitch" kv="{kv_rot}" forcerange="-200 200"/>
    <velocity name="insertion" joint="insertion" kv="{kv_lin}" forcerange="-200 200"/>
  </actuator>
  <sensor>
    <jointpos name="roll" joint="roll"/>
    <jointpos name="pitch" joint="pitch"/>
    <jointpos name="insertion" joint="insertion"/>
    <framepos name="tip_position" objtype="site" objname="tip"/>
    <framepos name="target_position" objtype="site" objname="target"/>
  </sensor>
</mujoco>
