<scene version="3.0.0">
    <!-- A truss bridge of thin bars with a deck of planks 1-3 voxels apart (held out) (scenes/assemblies.py): 3 parts' meshes, normalised to [-1, 1]^3. Lit as spot.xml. -->
    <default name="spp" value="128"/>
    <default name="res" value="256"/>
    <integrator type="path">
        <integer name="max_depth" value="3"/>
        <boolean name="hide_emitters" value="true"/>
    </integrator>
    <shape type="obj" id="truss_steel">
        <string name="filename" value="assemblies/truss_steel.obj"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="0.450, 0.180, 0.100"/>
            <float name="alpha" value="0.25"/>
        </bsdf>
    </shape>
    <shape type="obj" id="truss_deck">
        <string name="filename" value="assemblies/truss_deck.obj"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="0.550, 0.400, 0.240"/>
            <float name="alpha" value="0.25"/>
        </bsdf>
    </shape>
    <shape type="obj" id="truss_bolts">
        <string name="filename" value="assemblies/truss_bolts.obj"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="0.200, 0.200, 0.220"/>
            <float name="alpha" value="0.25"/>
        </bsdf>
    </shape>
    <emitter type="directional">
        <vector name="direction" value="-0.45, -0.75, -0.5"/>
        <rgb name="irradiance" value="3.0, 3.0, 3.0"/>
    </emitter>
    <emitter type="constant">
        <rgb name="radiance" value="0.25, 0.25, 0.25"/>
    </emitter>
</scene>
