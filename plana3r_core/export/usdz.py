"""scene.usdz: the plane instances as a USDZ package (iOS AR Quick Look, usdview, Blender, Omniverse ...).

    data = export_usdz(recon)                  # planes in their palette colours
    data = export_usdz(recon, textured=True)   # planes textured from the photos ("glb_textured" asked for)

Written with usd-core (Pixar's `pxr`).  Stage metadata: metersPerUnit = 1 (metres), upAxis = "Y",
defaultPrim = /Scene (kind "component").  The geometry is scene.glb's (`export/glb.py`: the member
rectangles snapped onto each instance plane, two triangles each, the same texture view and texture
coordinates), with the vertices rotated from the export frame's world into Y-up axes by the same proper
rotation as the GLB's root node (`ExportFrame.yup_from_world`): for options.frame `camera` 180° about x
(x right, y up, z towards camera 1), for `gravity` -90° about x from the z-up gravity world (the floor is
y = 0 where its height is known). The frame is recorded in the layer's customLayerData and /Scene's
customData (export/frame.py's `metadata`).

    /Scene                       Xform; customData: frame and plane conventions
      /Scene/Planes/plane_001    Mesh (doubleSided, displayColor); customData: plane_id, normal, offset_m ...
      /Scene/Looks/...           UsdPreviewSurface materials: one per plane colour, or per texture view
                                 (UsdUVTexture of textures/view_NN.jpg, st = (u, 1 - v) of the GLB's UVs)

The package is assembled by `UsdUtils.CreateNewARKitUsdzPackage` (the layer and its textures, uncompressed
and 64-byte aligned as the USDZ specification requires).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from plana3r_core.export import glb
from plana3r_core.export.frame import ExportFrame, camera_frame
from plana3r_core.export.images import image_name, jpeg_bytes
from plana3r_core.reconstruction import Reconstruction


def _material(stage, path: str, colour: tuple[float, float, float] | None, texture: str | None):
    """A UsdPreviewSurface material: constant diffuse `colour`, or diffuse from the texture file."""
    from pxr import Sdf, UsdShade

    mat = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/PreviewSurface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    diffuse = shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    if texture is None:
        diffuse.Set(colour)
    else:
        st_reader = UsdShade.Shader.Define(stage, f"{path}/stReader")
        st_reader.CreateIdAttr("UsdPrimvarReader_float2")
        varname = mat.CreateInput("frame:stPrimvarName", Sdf.ValueTypeNames.String)
        varname.Set("st")
        st_reader.CreateInput("varname", Sdf.ValueTypeNames.String).ConnectToSource(varname)
        st_reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
        tex = UsdShade.Shader.Define(stage, f"{path}/Texture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(texture)
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_reader.ConnectableAPI(), "result")
        tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
        tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        diffuse.ConnectToSource(tex.ConnectableAPI(), "rgb")
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return mat


def build_stage(
    recon: Reconstruction, folder: Path, textured: bool = False, frame: ExportFrame | None = None
) -> Path:
    """Write scene.usdc (and its textures under folder/textures/) into `folder`; the layer's path."""
    from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdShade, Vt

    frame = frame or camera_frame(recon)
    recon = frame.apply(recon)
    usd_from_world = frame.yup_from_world
    path = Path(folder) / "scene.usdc"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/Scene")
    stage.SetDefaultPrim(root.GetPrim())
    Usd.ModelAPI(root.GetPrim()).SetKind(Kind.Tokens.component)
    extras = glb._scene_extras(recon, frame)
    if frame.name == "camera":
        where = "Y-up: usd = diag(1, -1, -1) @ camera 1 OpenCV (x right, y down, z forward), metres"
        before = " (camera 1 OpenCV frame, before the rotation)"
    else:
        where = "Y-up: usd = [[1,0,0],[0,0,1],[0,-1,0]] @ world, " + frame.describe()
        before = " (the z-up world, before the rotation)"
    root.GetPrim().SetCustomData(
        {
            "generator": "plana3r",
            "model": recon.model,
            "frame": where,
            "frame_option": frame.name,
            "plane_convention": extras["plane_convention"] + before,
        }
    )
    stage.GetRootLayer().customLayerData = _layer_data(frame)
    UsdGeom.Scope.Define(stage, "/Scene/Planes")
    UsdGeom.Scope.Define(stage, "/Scene/Looks")
    prims = recon.plane_primitives if recon.plane_primitives is not None else recon.primitives
    planes = [p for p in recon.planes if len(p.members)]
    if planes:
        pv = glb._plane_vertices(prims, planes)
        textures = glb._texture_images(recon) if textured else {}
        materials: dict = {}
        for k, plane in enumerate(planes):
            V = pv.V[pv.vstart[k] : pv.vstart[k] + 4 * pv.m[k]]
            mesh = UsdGeom.Mesh.Define(stage, f"/Scene/Planes/plane_{plane.id:03d}")
            P = V @ usd_from_world.T
            mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(P.astype(np.float32)))
            faces = glb._faces(int(pv.m[k])).astype(np.int32)
            mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
            mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.reshape(-1)))
            mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            mesh.CreateDoubleSidedAttr(True)
            lo, hi = P.min(0), P.max(0)
            mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]))
            colour = tuple(c / 255.0 for c in plane.colour)
            mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([Gf.Vec3f(*colour)]))
            mesh.GetPrim().SetCustomData(_plane_data(plane, frame))
            view = glb.texture_view(plane) if textured else None
            if view is None:
                key = ("colour", plane.colour)
                if key not in materials:
                    name = "plane_{:02x}{:02x}{:02x}".format(*plane.colour)
                    materials[key] = _material(stage, f"/Scene/Looks/{name}", colour, None)
            else:
                uv = glb._texture_uv(recon, view, V)
                st = np.stack([uv[:, 0], 1.0 - uv[:, 1]], 1).astype(np.float32)  # USD: origin bottom-left
                primvar = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
                    "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex
                )
                primvar.Set(Vt.Vec2fArray.FromNumpy(st))
                key = ("view", view)
                if key not in materials:
                    rel = f"textures/{image_name(view)}"
                    (Path(folder) / rel).parent.mkdir(exist_ok=True)
                    (Path(folder) / rel).write_bytes(jpeg_bytes(textures[view]))
                    texture = f"./{rel}"  # anchored to the layer ("textures/..." alone is a search path)
                    materials[key] = _material(stage, f"/Scene/Looks/view_{view + 1:02d}", None, texture)
            UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(materials[key])
    stage.GetRootLayer().Save()
    return path


def _layer_data(frame: ExportFrame) -> dict:
    """The frame as the layer's customLayerData (USD dictionaries: no None; vectors as double arrays,
    4x4 matrices flattened row-major under `<name>_row_major`)."""
    from pxr import Vt

    out = {}
    for k, v in frame.metadata().items():
        if v is None:
            continue
        if isinstance(v, list):
            if v and isinstance(v[0], list):
                v, k = [x for row in v for x in row], k + "_row_major"
            v = Vt.DoubleArray([float(x) for x in v])
        out[k] = v
    return out


def _plane_data(plane, frame: ExportFrame) -> dict:
    d = glb.plane_extras(plane)
    key = "normal_camera1_opencv" if frame.name == "camera" else "normal_world_z_up"
    return {
        "plane_id": int(d["plane_id"]),
        key: [float(x) for x in d["normal"]],
        "offset_m": float(d["offset_m"]),
        "area_m2": float(d["area_m2"]),
        "num_primitives": int(d["num_primitives"]),
    }


def export_usdz(recon: Reconstruction, textured: bool = False, frame: ExportFrame | None = None) -> bytes:
    """The USDZ bytes of a reconstruction (planes must have been built), in `frame`'s world."""
    from pxr import UsdUtils

    with tempfile.TemporaryDirectory(prefix="plana3r-usdz-") as d:
        layer = build_stage(recon, Path(d), textured, frame)
        out = Path(d) / "scene.usdz"
        if not UsdUtils.CreateNewARKitUsdzPackage(str(layer), str(out)):
            raise RuntimeError("usd-core could not package scene.usdz")
        return out.read_bytes()
