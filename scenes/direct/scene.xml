<?xml version="1.0" encoding="utf-8"?>
<!--
  direct: pssfarm's own "easy case" scene (written for this project, CC0).

  A closed box lit directly by a large ceiling light, with a diffuse block, a
  rough metal sphere and a glass sphere. Most of the image is direct light, so
  guiding has little to win here: it must not make things worse.

  Parameters (<default>): resx/resy (1:1), spp, max_depth.
-->
<scene version="3.0.0">
    <default name="resx" value="128"/>
    <default name="resy" value="128"/>
    <default name="spp" value="64"/>
    <default name="max_depth" value="8"/>

    <integrator type="path">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world">
            <lookat origin="0, 1, 3.4" target="0, 1, 0" up="0, 1, 0"/>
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
        <bsdf type="diffuse"><rgb name="reflectance" value="0.8, 0.8, 0.8"/></bsdf>
    </bsdf>
    <bsdf type="twosided" id="red">
        <bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.15, 0.1"/></bsdf>
    </bsdf>

    <!-- The box: x, z in [-1, 1], y in [0, 2]; the camera is inside it. -->
    <shape type="cube">
        <transform name="to_world">
            <scale x="1" y="1" z="3.6"/>
            <translate x="0" y="1" z="0"/>
        </transform>
        <ref id="white"/>
    </shape>

    <shape type="cube">
        <transform name="to_world">
            <scale x="0.3" y="0.45" z="0.3"/>
            <rotate y="1" angle="20"/>
            <translate x="-0.45" y="0.45" z="-0.3"/>
        </transform>
        <ref id="red"/>
    </shape>
    <shape type="sphere">
        <point name="center" x="0.45" y="0.3" z="0.1"/>
        <float name="radius" value="0.3"/>
        <bsdf type="roughconductor">
            <string name="material" value="Au"/>
            <float name="alpha" value="0.2"/>
        </bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="0.1" y="0.25" z="0.7"/>
        <float name="radius" value="0.25"/>
        <bsdf type="dielectric"/>
    </shape>

    <!-- The large light: most of the ceiling. -->
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="0.7" y="1.2" z="1"/>
            <rotate x="1" angle="90"/>
            <translate x="0" y="1.99" z="0"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0, 0, 0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="4, 4, 3.8"/></emitter>
    </shape>
</scene>
