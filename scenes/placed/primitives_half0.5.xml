<scene version="3.0.0">
    <!-- Made by scenes/generate.py from ../primitives.xml: its bounding box moved to half-size 0.5, centre (0, 0, 0). -->
    <!-- A sphere, a cube and a torus (meshes made by generate.py) that occlude one another, each with
         its own material. The group's bounding box fits [-1, 1]^3, centred. -->
    <default name="spp" value="128" />
    <default name="res" value="256" />
    <integrator type="path">
        <integer name="max_depth" value="3" />
        <boolean name="hide_emitters" value="true" />
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="45" />
        <string name="fov_axis" value="x" />
        <transform name="to_world">
            <lookat origin="0.599995, 0.799995, 2.04999" target="-2.32457e-06, -1.14738e-06, -1.99675e-06" up="0, 1, 0" />
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp" />
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res" />
            <integer name="height" value="$res" />
            <string name="pixel_format" value="rgba" />
            <rfilter type="box" />
        </film>
    </sensor>
    <shape type="obj" id="sphere">
        <string name="filename" value="../sphere.obj" />
        <transform name="to_world">
            <scale value="0.52861" />
            <translate value="-0.47139, -0.19541, 0.37501" />
            <translate value="-4.64916e-06, -2.29478e-06, -3.99351e-06" />
            <scale value="0.49999768" />
            <translate value="0, 0, 0" />
        </transform>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="0.75, 0.18, 0.15" />
            <float name="alpha" value="0.1" />
        </bsdf>
    </shape>
    <shape type="cube" id="cube">
        <transform name="to_world">
            <scale value="0.3806" />
            <rotate y="1" angle="30" />
            <rotate x="1" angle="15" />
            <translate value="0.4801, -0.40685, 0.057843" />
            <translate value="-4.64916e-06, -2.29478e-06, -3.99351e-06" />
            <scale value="0.49999768" />
            <translate value="0, 0, 0" />
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.25, 0.6, 0.3" />
        </bsdf>
    </shape>
    <shape type="obj" id="torus">
        <string name="filename" value="../torus.obj" />
        <transform name="to_world">
            <scale value="0.52861" />
            <rotate x="1" angle="20" />
            <rotate y="1" angle="-20" />
            <translate value="0.11007, 0.22748, -0.47076" />
            <translate value="-4.64916e-06, -2.29478e-06, -3.99351e-06" />
            <scale value="0.49999768" />
            <translate value="0, 0, 0" />
        </transform>
        <bsdf type="principled">
            <rgb name="base_color" value="0.2, 0.35, 0.8" />
            <float name="roughness" value="0.45" />
            <float name="metallic" value="0.0" />
        </bsdf>
    </shape>
    <emitter type="point">
        <point name="position" value="1.24999, 1.74999, 1.49999" />
        <rgb name="intensity" value="7.49993, 7.49993, 7.49993" />
    </emitter>
    <emitter type="constant">
        <rgb name="radiance" value="0.25, 0.25, 0.25" />
    </emitter>
</scene>
