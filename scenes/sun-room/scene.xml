<?xml version="1.0" encoding="utf-8"?>
<!--
  sun-room: pssfarm's own sun- and sky-lit interior (written for this project, CC0).

  A closed room, 6 x 6 x 2.6 m, whose only opening is one window. Outside is Mitsuba's `sunsky`:
  the sun shines through the window onto a glossy floor, the sky fills the window. Most of the
  room sees neither directly, so most unguided paths and most emitter samples bring back
  nothing (the class of scene where a directional guide is tempted and often loses to `path`),
  and the sun's small bright patch on glossy surfaces provokes fireflies. Z is up (Mitsuba 3's
  sky frame). Outside, a ground plane of ``ground`` metres either way, as exported interiors
  usually have (terrain, a street): the scene's bounding box is then far larger than the room.

  Parameters (<default>, override with mi.load_file(path, sun=0, ...)):
    sun        sun_scale: 1 the sun and the sky, 0 the sky alone
    roughness  the floor's and the sphere's roughness (alpha); lower is glossier
    ground     half the side of the ground plane outside, metres (0.01: practically none)
    resx/resy  film size (4:3)
    spp        samples per pixel of the scene's own sampler
    max_depth  path depth for Mitsuba's own integrator
-->
<scene version="3.0.0">
    <default name="sun" value="1"/>
    <default name="roughness" value="0.12"/>
    <default name="ground" value="60"/>
    <default name="resx" value="320"/>
    <default name="resy" value="240"/>
    <default name="spp" value="64"/>
    <default name="max_depth" value="10"/>

    <integrator type="path">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="75"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="-2.6, -2.6, 1.6" target="0.8, 1.5, 0.9" up="0, 0, 1"/>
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

    <!-- The sun stands 35 degrees high, in front of the window (the +y wall). -->
    <emitter type="sunsky">
        <vector name="sun_direction" x="0.35" y="0.67" z="0.65"/>
        <float name="turbidity" value="3"/>
        <float name="sun_scale" value="$sun"/>
        <float name="sky_scale" value="1"/>
    </emitter>

    <bsdf type="twosided" id="plaster">
        <bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.68, 0.64"/></bsdf>
    </bsdf>
    <bsdf type="twosided" id="ceiling">
        <bsdf type="diffuse"><rgb name="reflectance" value="0.8, 0.8, 0.8"/></bsdf>
    </bsdf>
    <bsdf type="roughplastic" id="floor">
        <string name="distribution" value="ggx"/>
        <float name="alpha" value="$roughness"/>
        <rgb name="diffuse_reflectance" value="0.35, 0.22, 0.12"/>
    </bsdf>
    <bsdf type="roughconductor" id="metal">
        <string name="material" value="Al"/>
        <float name="alpha" value="$roughness"/>
    </bsdf>
    <bsdf type="twosided" id="cloth">
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.3, 0.55"/></bsdf>
    </bsdf>

    <!-- Floor z = 0 and ceiling z = 2.6 over x, y in [-3, 3]. -->
    <shape type="rectangle">
        <transform name="to_world"><scale x="3" y="3"/></transform>
        <ref id="floor"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale x="3" y="3"/><rotate x="1" angle="180"/><translate z="2.6"/></transform>
        <ref id="ceiling"/>
    </shape>
    <!-- Walls x = -3, x = 3, y = -3 (closed). -->
    <shape type="rectangle">
        <transform name="to_world"><scale x="1.3" y="3"/><rotate y="1" angle="90"/><translate x="-3" z="1.3"/></transform>
        <ref id="plaster"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale x="1.3" y="3"/><rotate y="1" angle="-90"/><translate x="3" z="1.3"/></transform>
        <ref id="plaster"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale x="3" y="1.3"/><rotate x="1" angle="-90"/><translate y="-3" z="1.3"/></transform>
        <ref id="plaster"/>
    </shape>
    <!-- The window wall y = 3 around its opening x in [-0.9, 0.9], z in [0.9, 2.0]. -->
    <shape type="rectangle">  <!-- left of the window: x in [-3, -0.9] -->
        <transform name="to_world"><scale x="1.05" y="1.3"/><rotate x="1" angle="90"/><translate x="-1.95" y="3" z="1.3"/></transform>
        <ref id="plaster"/>
    </shape>
    <shape type="rectangle">  <!-- right of the window: x in [0.9, 3] -->
        <transform name="to_world"><scale x="1.05" y="1.3"/><rotate x="1" angle="90"/><translate x="1.95" y="3" z="1.3"/></transform>
        <ref id="plaster"/>
    </shape>
    <shape type="rectangle">  <!-- below the window: z in [0, 0.9] -->
        <transform name="to_world"><scale x="0.9" y="0.45"/><rotate x="1" angle="90"/><translate y="3" z="0.45"/></transform>
        <ref id="plaster"/>
    </shape>
    <shape type="rectangle">  <!-- above the window: z in [2.0, 2.6] -->
        <transform name="to_world"><scale x="0.9" y="0.3"/><rotate x="1" angle="90"/><translate y="3" z="2.3"/></transform>
        <ref id="plaster"/>
    </shape>

    <!-- The ground outside, just below the room's floor (which covers it inside). -->
    <bsdf type="diffuse" id="ground">
        <rgb name="reflectance" value="0.25, 0.3, 0.18"/>
    </bsdf>
    <shape type="rectangle">
        <transform name="to_world"><scale x="$ground" y="$ground"/><translate z="-0.02"/></transform>
        <ref id="ground"/>
    </shape>

    <!-- Furniture: a metal sphere, a low box, a sofa-like block against the back wall. -->
    <shape type="sphere">
        <point name="center" x="0.9" y="0.8" z="0.45"/>
        <float name="radius" value="0.45"/>
        <ref id="metal"/>
    </shape>
    <shape type="cube">
        <transform name="to_world"><scale x="0.6" y="0.4" z="0.3"/><translate x="-1.2" y="1.2" z="0.3"/></transform>
        <ref id="plaster"/>
    </shape>
    <shape type="cube">
        <transform name="to_world"><scale x="0.5" y="1.4" z="0.4"/><translate x="2.4" y="-0.8" z="0.4"/></transform>
        <ref id="cloth"/>
    </shape>
</scene>
