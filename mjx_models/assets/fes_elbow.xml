<!-- fes_elbow: elbow flexion/extension in the horizontal plane inside a passive weight-relief
     exoskeleton. The joint value is the elbow angle phi (180 deg = fully extended).
     Units: m, kg, s, rad. Python str.format fills the braced fields from the config. -->
<mujoco model="fes_elbow">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" density="0"/>
  </default>
  <worldbody>
    <camera name="overview" pos="-0.15 -0.7 0.8" mode="targetbody" target="forearm"/>
    <light pos="0 0 2" dir="0 0 -1"/>
    <geom name="table" type="box" size="0.5 0.5 0.01" pos="0 0 -0.05" rgba="0.85 0.85 0.85 1"/>
    <geom name="upper_arm" type="capsule" fromto="0 0 0 -0.3 0 0" size="0.04" rgba="0.9 0.75 0.65 1"/>
    <body name="forearm">
      <joint name="elbow" axis="0 0 1" range="60 170" stiffness="{stiffness}" springref="{rest_deg}"
             damping="{damping}" armature="0.002"/>
      <inertial pos="-{com} 0 0" mass="{mass}" diaginertia="0.002 {icom} {icom}"/>
      <geom type="capsule" fromto="0 0 0 -0.27 0 0" size="0.035" rgba="0.9 0.75 0.65 1"/>
      <geom type="box" size="0.16 0.05 0.01" pos="-0.16 0 -0.04" rgba="0.2 0.4 0.8 0.6"/>
      <site name="wrist" pos="-0.27 0 0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="muscles" joint="elbow" gear="1"/>
  </actuator>
  <sensor>
    <jointpos name="angle" joint="elbow"/>
    <jointvel name="angular_velocity" joint="elbow"/>
  </sensor>
</mujoco>
