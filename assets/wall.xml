<!-- One arena wall: a static box, contype 0 / conaffinity 2 (wall bit).
     Its half-sizes and position are set by mjmarl.scene. -->
<mujoco model="wall">
  <worldbody>
    <body name="wall">
      <geom name="box" type="box" size="1 0.05 0.15" pos="0 0 0.15"
            contype="0" conaffinity="2" rgba="0.45 0.45 0.5 1"/>
    </body>
  </worldbody>
</mujoco>
