<?xml version="1.0" encoding="utf-8"?>
<!--
  door-gap: pssfarm's own "hard case" scene (written for this project, CC0).

  Two rooms side by side inside one closed shell. The camera stands in room A
  (x < 1); the only light is an area light on the ceiling of room B (x > 1).
  The two rooms share a wall with a doorway whose door stands ajar by `frame`
  degrees, so room A is lit only through the gap: most unguided paths from the
  camera never find the light (the seed paper's "Ajar door" situation).

  Parameters (<default>, override with mi.load_file(path, frame=..., ...)):
    frame      door opening angle in degrees; batch animations step it per frame
    resx/resy  film size (16:9)
    spp        samples per pixel of the scene's own sampler
    max_depth  path depth for Mitsuba's own integrator
-->
<scene version="3.0.0">
    <default name="frame" value="12"/>
    <default name="resx" value="320"/>
    <default name="resy" value="180"/>
    <default name="spp" value="64"/>
    <default name="max_depth" value="8"/>

    <integrator type="path">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="70"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="-3.6, 1.5, -1.2" target="1, 0.8, 0.2" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resx"/>
            <integer name="height" value="$resy"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <bsdf type="twosided" id="white">
        <bsdf type="diffuse"><rgb name="reflectance" value="0.75, 0.75, 0.72"/></bsdf>
    </bsdf>
    <bsdf type="twosided" id="wood">
        <bsdf type="diffuse"><rgb name="reflectance" value="0.55, 0.35, 0.2"/></bsdf>
    </bsdf>
    <bsdf type="twosided" id="blue">
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.3, 0.6"/></bsdf>
    </bsdf>

    <!-- The closed shell around both rooms: x in [-4, 4], y in [0, 2.5], z in [-2, 2]. -->
    <shape type="cube">
        <transform name="to_world">
            <scale x="4" y="1.25" z="2"/>
            <translate x="0" y="1.25" z="0"/>
        </transform>
        <ref id="white"/>
    </shape>

    <!-- The dividing wall at x = 1 (0.1 thick) with a doorway z in [-0.5, 0.3], y in [0, 2]. -->
    <shape type="cube">  <!-- wall part z in [-2, -0.5] -->
        <transform name="to_world">
            <scale x="0.05" y="1.25" z="0.75"/>
            <translate x="1" y="1.25" z="-1.25"/>
        </transform>
        <ref id="white"/>
    </shape>
    <shape type="cube">  <!-- wall part z in [0.3, 2] -->
        <transform name="to_world">
            <scale x="0.05" y="1.25" z="0.85"/>
            <translate x="1" y="1.25" z="1.15"/>
        </transform>
        <ref id="white"/>
    </shape>
    <shape type="cube">  <!-- lintel above the doorway, y in [2, 2.5] -->
        <transform name="to_world">
            <scale x="0.05" y="0.25" z="0.4"/>
            <translate x="1" y="2.25" z="-0.1"/>
        </transform>
        <ref id="white"/>
    </shape>

    <!-- The door: 0.8 wide, 2 high, 0.04 thick, hinged on its z = 0.3 edge
         (room B side of the wall) and swung into room B by `frame` degrees. -->
    <shape type="cube">
        <transform name="to_world">
            <scale x="0.02" y="1" z="0.4"/>
            <translate x="0.02" y="1" z="-0.4"/>
            <rotate y="-1" angle="$frame"/>
            <translate x="1.05" y="0" z="0.3"/>
        </transform>
        <ref id="wood"/>
    </shape>

    <!-- Room A furniture, so the spilled light has something to land on. -->
    <shape type="cube">
        <transform name="to_world">
            <scale x="0.35" y="0.35" z="0.35"/>
            <rotate y="1" angle="25"/>
            <translate x="-0.6" y="0.35" z="0.9"/>
        </transform>
        <ref id="blue"/>
    </shape>
    <shape type="sphere">
        <point name="center" x="-1.4" y="0.4" z="-1.1"/>
        <float name="radius" value="0.4"/>
        <ref id="white"/>
    </shape>

    <!-- The only light: on the ceiling of room B, facing down. -->
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="0.5" y="0.5" z="1"/>
            <rotate x="1" angle="90"/>
            <translate x="2.8" y="2.49" z="0"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0, 0, 0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="200, 185, 150"/></emitter>
    </shape>
</scene>
