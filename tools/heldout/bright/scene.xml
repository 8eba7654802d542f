<scene version="3.0.0">
  <integrator type="path"><integer name="max_depth" value="8"/></integrator>
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0, 1, 3.6" target="0, 0.9, 0" up="0, 1, 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="16"/></sampler>
    <film type="hdrfilm"><integer name="width" value="256"/><integer name="height" value="256"/>
      <rfilter type="box"/></film>
  </sensor>
  <bsdf type="diffuse" id="white"><rgb name="reflectance" value="0.7, 0.7, 0.7"/></bsdf>
  <bsdf type="diffuse" id="red"><rgb name="reflectance" value="0.6, 0.1, 0.1"/></bsdf>
  <bsdf type="roughconductor" id="plate"><string name="material" value="Al"/><float name="alpha" value="0.05"/></bsdf>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/><scale x="2" y="1" z="2"/></transform><ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><scale x="2" y="2"/><translate y="1" z="-1.2"/></transform><ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><rotate y="1" angle="90"/><scale x="2" y="2"/><translate x="-1.3" y="1"/></transform><ref id="red"/></shape>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="90"/><scale x="2" y="1" z="2"/><translate y="2.2"/></transform><ref id="white"/></shape>
  <!-- a glossy plate on the floor -->
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/><scale x="0.6" y="1" z="0.4"/><translate x="0.3" y="0.01" z="0.2"/></transform><ref id="plate"/></shape>
  <!-- small, very bright lights, and a dim large one -->
  <shape type="sphere"><point name="center" x="-0.5" y="1.5" z="-0.6"/><float name="radius" value="0.012"/>
    <emitter type="area"><rgb name="radiance" value="1600, 1500, 1300"/></emitter></shape>
  <shape type="sphere"><point name="center" x="0.6" y="0.6" z="-0.4"/><float name="radius" value="0.02"/>
    <emitter type="area"><rgb name="radiance" value="400, 500, 700"/></emitter></shape>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="90"/><scale x="0.3" y="1" z="0.3"/><translate y="2.19"/></transform>
    <emitter type="area"><rgb name="radiance" value="3, 3, 3"/></emitter></shape>
</scene>
