<?xml version="1.0" encoding="utf-8"?>
<!--
  many-lights: pssfarm's own many-light scene (written for this project, CC0).

  An open room under a dim sky (constant environment emitter) lit by four small area lights
  of different power, a point light and a spot light; a partition hides two of the area
  lights from the left half of the floor. Each point of the scene gets most of its direct
  light from one or two emitters: the case the light guide (worker/guiding/light_guide.py)
  is for. It also has every kind of emitter NEE must handle: area, delta and environment.

  Parameters (<default>): resx/resy (16:9), spp, max_depth.
-->
<scene version="3.0.0">
    <default name="resx" value="160"/>
    <default name="resy" value="90"/>
    <default name="spp" value="64"/>
    <default name="max_depth" value="8"/>

    <integrator type="path">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="60"/>
        <transform name="to_world">
            <lookat origin="0, 2.2, 4.5" target="0, 0.6, 0" up="0, 1, 0"/>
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
        <bsdf type="diffuse"><rgb name="reflectance" value="0.75, 0.75, 0.75"/></bsdf>
    </bsdf>
    <bsdf type="twosided" id="green">
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.6, 0.25"/></bsdf>
    </bsdf>

    <emitter type="constant">
        <rgb name="radiance" value="0.05, 0.06, 0.08"/>
    </emitter>

    <!-- Floor (y = 0) and back wall (z = -2). -->
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="3" y="3"/>
            <rotate x="1" angle="-90"/>
        </transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="3" y="1.5"/>
            <translate y="1.5" z="-2"/>
        </transform>
        <ref id="white"/>
    </shape>
    <!-- The partition: x = 0, from the back wall to z = 1, 1.2 high. -->
    <shape type="cube">
        <transform name="to_world">
            <scale x="0.05" y="0.6" z="1.5"/>
            <translate y="0.6" z="-0.5"/>
        </transform>
        <ref id="green"/>
    </shape>
    <shape type="sphere">
        <point name="center" x="-1.2" y="0.4" z="0.3"/>
        <float name="radius" value="0.4"/>
        <bsdf type="roughconductor">
            <string name="material" value="Au"/>
            <float name="alpha" value="0.2"/>
        </bsdf>
    </shape>

    <!-- Four small area lights facing down, right of the partition, low, so that the partition
         shadows the left half of the floor from them; of different power. -->
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="0.1" y="0.1"/>
            <rotate x="1" angle="90"/>
            <translate x="0.6" y="0.9" z="-1.2"/>
        </transform>
        <ref id="white"/>
        <emitter type="area"><rgb name="radiance" value="60, 50, 40"/></emitter>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="0.1" y="0.1"/>
            <rotate x="1" angle="90"/>
            <translate x="1.6" y="0.9" z="0.2"/>
        </transform>
        <ref id="white"/>
        <emitter type="area"><rgb name="radiance" value="20, 30, 60"/></emitter>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="0.08" y="0.08"/>
            <rotate x="1" angle="90"/>
            <translate x="-1.5" y="1.8" z="-1.5"/>
        </transform>
        <ref id="white"/>
        <emitter type="area"><rgb name="radiance" value="120, 110, 90"/></emitter>
    </shape>
    <shape type="sphere">
        <point name="center" x="2.4" y="0.3" z="-1.6"/>
        <float name="radius" value="0.05"/>
        <emitter type="area"><rgb name="radiance" value="200, 80, 40"/></emitter>
    </shape>
    <emitter type="point">
        <point name="position" x="-0.6" y="0.5" z="1.2"/>
        <rgb name="intensity" value="0.6, 0.6, 0.5"/>
    </emitter>
    <emitter type="spot">
        <transform name="to_world">
            <lookat origin="-2, 2.5, 1" target="-1.2, 0, -0.5"/>
        </transform>
        <rgb name="intensity" value="8, 8, 7"/>
        <float name="cutoff_angle" value="25"/>
    </emitter>
</scene>
