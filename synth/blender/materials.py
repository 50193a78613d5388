"""MaterialSpec -> Blender node material (procedural textures, no bump: geometry stays exact)."""

from __future__ import annotations

import bpy

from synth.materials import MaterialSpec

_TEX = {
    "wood": "wave", "fabric": "noise_fine", "plaster": "noise", "tiles": "brick", "brick": "brick",
    "poster": "magic", "screen": "magic", "metal": "noise", "plastic": "noise", "glass": "noise",
    "asphalt": "noise_fine", "concrete": "noise", "foliage": "voronoi", "paint": "noise", "bark": "wave",
    "grass": "noise_fine", "marking": "noise", "paper": "noise",
}


def _ramp(nt, fac_socket, a, b):
    ramp = nt.nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.elements[0].color = (*a, 1.0)
    ramp.color_ramp.elements[1].color = (*b, 1.0)
    nt.links.new(fac_socket, ramp.inputs["Factor"])
    return ramp.outputs["Color"]


def make_material(spec: MaterialSpec, name: str) -> bpy.types.Material:
    mat = bpy.data.materials.new(name)
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    if spec.metallic > 0 or spec.roughness < 0.5:
        bsdf = nt.nodes.new("ShaderNodeBsdfPrincipled")
        bsdf.inputs["Roughness"].default_value = spec.roughness
        bsdf.inputs["Metallic"].default_value = spec.metallic
    else:  # matte surfaces: a plain diffuse lobe renders ~2x cheaper than the full Principled BSDF
        bsdf = nt.nodes.new("ShaderNodeBsdfDiffuse")
        bsdf.inputs["Color"].identifier
    nt.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    mat.diffuse_color = (*spec.mean_color, 1.0)
    if tuple(spec.color_a) == tuple(spec.color_b):  # flat ("poor" texture)
        bsdf.inputs[0].default_value = (*spec.color_a, 1.0)
        return mat
    coord = nt.nodes.new("ShaderNodeTexCoord")
    mapping = nt.nodes.new("ShaderNodeMapping")
    mapping.inputs["Location"].default_value = (spec.seed, 0.37 * spec.seed, 0.71 * spec.seed)
    nt.links.new(coord.outputs["Object"], mapping.inputs["Vector"])
    vec = mapping.outputs["Vector"]
    kind = _TEX[spec.kind]
    if kind == "wave":
        t = nt.nodes.new("ShaderNodeTexWave")
        t.inputs["Scale"].default_value = spec.scale
        t.inputs["Distortion"].default_value = 6.0
        t.inputs["Detail"].default_value = 2.0
        t.inputs["Detail Scale"].default_value = 1.5
        nt.links.new(vec, t.inputs["Vector"])
        color = _ramp(nt, t.outputs["Factor"], spec.color_a, spec.color_b)
    elif kind == "brick":
        t = nt.nodes.new("ShaderNodeTexBrick")
        t.inputs["Scale"].default_value = spec.scale
        t.inputs["Color1"].default_value = (*spec.color_a, 1.0)
        t.inputs["Color2"].default_value = (*[0.8 * c for c in spec.color_a], 1.0)
        t.inputs["Mortar"].default_value = (*spec.color_b, 1.0)
        t.inputs["Mortar Size"].default_value = 0.03
        nt.links.new(vec, t.inputs["Vector"])
        color = t.outputs["Color"]
    elif kind == "magic":
        t = nt.nodes.new("ShaderNodeTexMagic")
        t.inputs["Scale"].default_value = spec.scale
        t.inputs["Distortion"].default_value = 2.0
        t.turbulence_depth = 3
        nt.links.new(vec, t.inputs["Vector"])
        v = nt.nodes.new("ShaderNodeTexVoronoi")
        v.inputs["Scale"].default_value = spec.scale * 0.7
        nt.links.new(vec, v.inputs["Vector"])
        mix = nt.nodes.new("ShaderNodeMix")
        mix.data_type = "RGBA"
        mix.inputs[0].default_value = 0.5
        nt.links.new(t.outputs["Color"], mix.inputs[6])
        nt.links.new(_ramp(nt, v.outputs["Distance"], spec.color_a, spec.color_b), mix.inputs[7])
        color = mix.outputs[2]
    elif kind == "voronoi":
        t = nt.nodes.new("ShaderNodeTexVoronoi")
        t.inputs["Scale"].default_value = spec.scale
        nt.links.new(vec, t.inputs["Vector"])
        color = _ramp(nt, t.outputs["Distance"], spec.color_a, spec.color_b)
    else:
        t = nt.nodes.new("ShaderNodeTexNoise")
        t.inputs["Scale"].default_value = spec.scale * (3.0 if kind == "noise_fine" else 1.0)
        t.inputs["Detail"].default_value = 3.0
        t.inputs["Roughness"].default_value = 0.6
        nt.links.new(vec, t.inputs["Vector"])
        color = _ramp(nt, t.outputs["Factor"], spec.color_a, spec.color_b)
    nt.links.new(color, bsdf.inputs[0])
    return mat
