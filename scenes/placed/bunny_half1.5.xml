<scene version="3.0.0">
    <!-- Made by scenes/generate.py from ../bunny.xml: its bounding box moved to half-size 1.5, centre (0, 0, 0). -->
    <!-- Stanford bunny (Stanford 3D Scanning Repository): fine scanned detail, lit by an
         environment map (sky.exr, made by generate.py). Normalised to fit [-1, 1]^3, centred. -->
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
            <lookat origin="0.75, 1.8, 6.45" target="8.9407e-08, 4.47035e-08, -4.47035e-08" up="0, 1, 0" />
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
    <bsdf type="principled" id="bunny_material">
        <rgb name="base_color" value="0.78, 0.72, 0.62" />
        <float name="roughness" value="0.55" />
        <float name="metallic" value="0.0" />
        <float name="specular" value="0.5" />
    </bsdf>
    <shape type="obj" id="bunny">
        <string name="filename" value="../stanford-bunny.obj" />
        <transform name="to_world">
            <translate x="0.0168405" y="-0.110154" z="0.001537" />
            <scale value="12.8453" />
            <translate value="5.96046e-08, 2.98023e-08, -2.98023e-08" />
            <scale value="1.4999997" />
            <translate value="0, 0, 0" />
        </transform>
        <ref id="bunny_material" />
    </shape>
    <emitter type="envmap">
        <string name="filename" value="../sky.exr" />
        <float name="scale" value="1.0" />
    </emitter>
</scene>
