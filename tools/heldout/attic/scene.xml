<scene version="3.0.0">
  <!-- a closed room lit only through a narrow slot in one wall: mostly indirect light -->
  <integrator type="path"><integer name="max_depth" value="12"/></integrator>
  <sensor type="perspective">
    <float name="fov" value="60"/>
    <transform name="to_world"><lookat origin="1.6, 1.2, 1.6" target="-0.6, 0.8, -0.8" up="0, 1, 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="16"/></sampler>
    <film type="hdrfilm"><integer name="width" value="256"/><integer name="height" value="256"/>
      <rfilter type="box"/></film>
  </sensor>
  <bsdf type="twosided" id="wall"><bsdf type="diffuse">
    <texture type="checkerboard" name="reflectance">
      <rgb name="color0" value="0.7, 0.68, 0.6"/><rgb name="color1" value="0.55, 0.5, 0.45"/>
      <transform name="to_uv"><scale x="12" y="12"/></transform>
    </texture>
  </bsdf></bsdf>
  <bsdf type="twosided" id="wood"><bsdf type="diffuse"><rgb name="reflectance" value="0.45, 0.28, 0.15"/></bsdf></bsdf>
  <bsdf type="diffuse" id="green"><rgb name="reflectance" value="0.15, 0.45, 0.2"/></bsdf>
  <!-- floor, ceiling, walls of a 4 x 2.4 x 4 room -->
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/><scale x="2" y="1" z="2"/></transform><ref id="wood"/></shape>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="90"/><scale x="2" y="1" z="2"/><translate y="2.4"/></transform><ref id="wall"/></shape>
  <shape type="rectangle"><transform name="to_world"><scale x="2" y="1.2"/><translate y="1.2" z="-2"/></transform><ref id="wall"/></shape>
  <shape type="rectangle"><transform name="to_world"><rotate y="1" angle="180"/><scale x="2" y="1.2"/><translate y="1.2" z="2"/></transform><ref id="wall"/></shape>
  <shape type="rectangle"><transform name="to_world"><rotate y="1" angle="-90"/><scale z="2" y="1.2"/><translate x="2" y="1.2"/></transform><ref id="wall"/></shape>
  <!-- the left wall in two parts with a slot between them -->
  <shape type="rectangle"><transform name="to_world"><rotate y="1" angle="90"/><scale z="2" y="0.85"/><translate x="-2" y="0.85"/></transform><ref id="wall"/></shape>
  <shape type="rectangle"><transform name="to_world"><rotate y="1" angle="90"/><scale z="2" y="0.3"/><translate x="-2" y="2.1"/></transform><ref id="wall"/></shape>
  <!-- outside the slot, a bright panel facing in -->
  <shape type="rectangle"><transform name="to_world"><rotate y="1" angle="90"/><scale x="2" y="0.6"/><translate x="-2.6" y="1.6"/></transform>
    <emitter type="area"><rgb name="radiance" value="60, 55, 45"/></emitter></shape>
  <!-- furniture -->
  <shape type="cube"><transform name="to_world"><scale x="0.5" y="0.4" z="0.3"/><translate x="-0.8" y="0.4" z="-1.2"/></transform><ref id="wood"/></shape>
  <shape type="cube"><transform name="to_world"><scale x="0.25" y="0.25" z="0.25"/><rotate y="1" angle="30"/><translate x="0.4" y="0.25" z="-0.4"/></transform><ref id="green"/></shape>
  <shape type="cylinder"><point name="p0" x="-1.2" y="0" z="0.6"/><point name="p1" x="-1.2" y="1.4" z="0.6"/><float name="radius" value="0.05"/><ref id="wood"/></shape>
</scene>
