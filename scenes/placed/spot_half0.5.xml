<scene version="3.0.0">
    <!-- Made by scenes/generate.py from ../spot.xml: its bounding box moved to half-size 0.5, centre (0, 0, 0). -->
    <!-- Spot the cow (Keenan Crane, public domain / CC0): smooth, textured, glossy.
         The default scene of npr-mi. The mesh is normalised so its bounding box fits [-1, 1]^3, centred. -->
    <default name="spp" value="128" />
    <default name="res" value="256" />
    <integrator type="path">
        <integer name="max_depth" value="3" />
        <boolean name="hide_emitters" value="true" />
    </integrator>
    <!-- a preview camera (npr-mi datasets place their own cameras) -->
    <sensor type="perspective">
        <float name="fov" value="45" />
        <string name="fov_axis" value="x" />
        <transform name="to_world">
            <lookat origin="1.3, 0.749997, 1.69999" target="0, 0, 2.6822e-07" up="0, 1, 0" />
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
    <bsdf type="roughplastic" id="spot_material">
        <texture type="checkerboard" name="diffuse_reflectance">
            <rgb name="color0" value="0.80, 0.50, 0.28" />
            <rgb name="color1" value="0.62, 0.34, 0.18" />
            <transform name="to_uv">
                <scale x="6" y="6" />
            </transform>
        </texture>
        <float name="alpha" value="0.2" />
    </bsdf>
    <shape type="obj" id="spot">
        <string name="filename" value="../spot.obj" />
        <transform name="to_world">
            <translate x="0" y="-0.108431" z="-0.190046" />
            <scale value="1.16421" />
            <translate value="-0, -0, 5.36442e-07" />
            <scale value="0.4999983" />
            <translate value="0, 0, 0" />
        </transform>
        <ref id="spot_material" />
    </shape>
    <!-- key light from the upper front right; `direction` is the direction the light travels -->
    <emitter type="directional">
        <vector name="direction" value="-0.45, -0.75, -0.5" />
        <rgb name="irradiance" value="3.0, 3.0, 3.0" />
    </emitter>
    <!-- ambient -->
    <emitter type="constant">
        <rgb name="radiance" value="0.25, 0.25, 0.25" />
    </emitter>
</scene>
