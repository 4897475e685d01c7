"""A robot's own geometry from its URDF, as visual-only MJCF geoms for the MuJoCo model.

Pinocchio's URDF parser (`pin.buildGeomFromUrdf`) reads each link's `<visual>` and
`<collision>` elements into geometry objects already placed in the frame of their parent
joint, which is the MuJoCo body frame of tankctl.tools.sim.mjmodel; so the geoms go into that
body at `GeometryObject.placement` with no further transform, and locked joints
(reduced models) are handled by Pinocchio.

Per link, the first of these that MuJoCo can draw wins, and the choice is counted in
`Visuals.kinds` (and printed by callers):
1. the link's visual geometry, if every piece is a primitive (box, cylinder, sphere,
   capsule) or a mesh Pinocchio loaded: a file MuJoCo reads (STL, OBJ) goes in as it is,
   any other (example-robot-data ships COLLADA .dae visuals, which MuJoCo cannot decode) as
   the triangles Pinocchio loaded, written to a cached STL (tankctl.tools.see.meshes);
2. else (a visual MuJoCo cannot draw) its collision geometry under the same rule;
3. else nothing for that link, and its body keeps mjmodel's capsules.
A link without any visual in a URDF that has visuals is not drawn (`undrawn`): its
collision geometry is a safety or contact volume the author chose not to show (TIAGo's
hand_safety_box would hide the hand). A URDF with collision geometry only is drawn from it.

Either way MuJoCo draws the surface Pinocchio places: tests/test_visuals.py holds mesh
vertices in MuJoCo's world equal to Pinocchio's `updateGeometryPlacements` of the same
vertices at random joint angles, for every arm shipped by name that has meshes.

The geoms inherit mjmodel's geom defaults (contype = conaffinity = 0, group 1, mass 0, and
the compiler's inertiafromgeom="false"): the dynamics are bit-for-bit those of the model
without them (tests/test_visuals.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import pinocchio as pin

from tankctl.tools.see.meshes import cached_stl
from tankctl.tools.sim.mjmodel import _num, _pose  # one number format and pose convention for the whole MJCF

READABLE_MESHES = (".stl", ".obj")
KINDS = ("visual", "collision", "capsules", "undrawn")
# URDF colours that only mean "no colour given" (Pinocchio's default and plain white).
_NO_COLOUR = ((0.9, 0.9, 0.9, 1.0), (1.0, 1.0, 1.0, 1.0))
# Materials that read well under the renderer's lights: light links, dark every other body.
MATERIALS = (
    ("tk_light", "0.86 0.87 0.89 1", "0.5", "0.4"),
    ("tk_dark", "0.30 0.32 0.36 1", "0.4", "0.5"),
)


@dataclass
class Visuals:
    """MJCF pieces: `assets` for `<asset>`, `geoms[j]` for the body of joint j (0: world)."""

    assets: list[str] = field(default_factory=list)
    geoms: dict[int, list[str]] = field(default_factory=dict)
    kinds: dict[str, list[str]] = field(default_factory=lambda: {k: [] for k in KINDS})  # kind -> links
    capsule_joints: set[int] = field(default_factory=set)  # bodies that keep mjmodel's capsules
    problems: list[str] = field(default_factory=list)  # why Pinocchio read no geometry of a kind

    @property
    def n_mesh_geoms(self) -> int:
        return sum(g.count('type="mesh"') for lines in self.geoms.values() for g in lines)

    def summary(self, name: str) -> str:
        """One line: which links got which geometry."""
        parts = [f"{len(v)} {'without a visual (not drawn)' if k == 'undrawn' else k}"
                 for k, v in self.kinds.items() if v]
        why = f" ({'; '.join(self.problems)})" if self.problems else ""
        return f"{name}: geometry per link: {', '.join(parts) or 'none (capsules)'}{why}"


def _shape(obj) -> tuple[str, str, str] | None:
    """(MJCF type + size attributes, mesh file or "", mesh scale) of a Pinocchio geometry
    object, None if MuJoCo cannot draw it."""
    g = obj.geometry
    kind = type(g).__name__
    if kind == "Box":
        return f'type="box" size="{_num(g.halfSide)}"', "", ""
    if kind == "Sphere":
        return f'type="sphere" size="{_num([g.radius])}"', "", ""
    if kind in ("Cylinder", "Capsule"):
        return f'type="{kind.lower()}" size="{_num([g.radius, g.halfLength])}"', "", ""
    path = Path(obj.meshPath)
    if obj.meshPath and path.suffix.lower() in READABLE_MESHES and path.is_file():
        return 'type="mesh"', str(path), _num(obj.meshScale)
    converted = cached_stl(g)  # Pinocchio's own triangles, its scale applied
    if converted is not None:
        return 'type="mesh"', str(converted), _num([1.0, 1.0, 1.0])
    return None


def _by_link(geom_model, model: pin.Model) -> dict[str, list]:
    out: dict[str, list] = {}
    for obj in geom_model.geometryObjects:
        out.setdefault(model.frames[obj.parentFrame].name, []).append(obj)
    return out


def _geometry(model: pin.Model, urdf: Path, kind, problems: list[str]) -> dict[str, list]:
    dirs = [str(p) for p in urdf.resolve().parents][:6]  # package:// roots near the URDF
    try:
        return _by_link(pin.buildGeomFromUrdf(model, str(urdf), kind, package_dirs=dirs), model)
    except (RuntimeError, ValueError) as exc:  # meshes Pinocchio cannot find or parse: none of this kind
        problems.append(f"{str(kind).rsplit('.', 1)[-1].lower()} geometry unreadable: {str(exc).splitlines()[0][:120]}")
        return {}


def robot_visuals(model: pin.Model, source: str | Path) -> Visuals:
    """The visual geoms of `model` (built from the URDF `source`); empty (capsules
    everywhere) for a non-URDF source."""
    vis = Visuals()
    source = Path(source)
    if source.suffix.lower() != ".urdf" or not source.is_file():
        return vis
    candidates = {"visual": _geometry(model, source, pin.GeometryType.VISUAL, vis.problems),
                  "collision": _geometry(model, source, pin.GeometryType.COLLISION, vis.problems)}
    meshes: dict[tuple[str, str], str] = {}  # (file, scale) -> asset name
    names: set[str] = set()  # geom names: Pinocchio's geometry object names
    drawn_kinds = ("visual", "collision") if candidates["visual"] else ("collision",)
    for link in dict.fromkeys([*candidates["visual"], *candidates["collision"]]):
        if candidates["visual"] and link not in candidates["visual"]:  # no visual on purpose (a safety volume)
            vis.kinds["undrawn"].append(link)
            continue
        for kind in drawn_kinds:
            objs = candidates[kind].get(link, [])
            shapes = [_shape(o) for o in objs]
            if objs and all(s is not None for s in shapes):
                break
        else:
            vis.kinds["capsules"].append(link)
            vis.capsule_joints.update(o.parentJoint for k in candidates for o in candidates[k].get(link, []))
            continue
        vis.kinds[kind].append(link)
        for obj, (attrs, mesh_file, scale) in zip(objs, shapes):
            if mesh_file:
                key = (mesh_file, scale)
                if key not in meshes:
                    meshes[key] = f"mesh{len(meshes)}"
                    # inertia="shell": MuJoCo refuses a flat or open mesh's volume, and these geoms are massless
                    vis.assets.append(f'<mesh name="{meshes[key]}" file={quoteattr(mesh_file)} scale="{key[1]}" '
                                      'inertia="shell"/>')
                attrs += f' mesh="{meshes[key]}"'
            colour = tuple(round(float(c), 4) for c in obj.meshColor)
            material = MATERIALS[obj.parentJoint % 2]  # rgba too: the geom default's rgba beats a material's
            rgba = _num(colour) if obj.overrideMaterial and colour not in _NO_COLOUR else material[1]
            look = f'material="{material[0]}" rgba="{rgba}"'
            gname = obj.name if obj.name not in names else f"{obj.name}_{kind}"  # MuJoCo wants unique names
            names.add(gname)
            vis.geoms.setdefault(obj.parentJoint, []).append(
                f"<geom name={quoteattr(gname)} {attrs} {_pose(obj.placement)} {look}/>")
    if vis.geoms:
        vis.assets += [f'<material name="{n}" rgba="{c}" specular="{s}" shininess="{h}"/>' for n, c, s, h in MATERIALS]
    return vis


def robot_mjcf(robot, sites=(), name: str | None = None, stream=None, attachments=None) -> str:
    """MJCF of a tankctl Robot with its own geometry (`robot_visuals`) for rendering (and
    `attachments`, e.g. a scene's table, tankctl.tools.sim.mjmodel.Attachments); writes the
    one-line summary of which geometry each link got to `stream` if given."""
    from tankctl.tools.sim.mjmodel import mjcf_from_model

    vis = robot_visuals(robot.model, robot.source)
    if stream is not None:
        stream.write(vis.summary(name or robot.name) + "\n")
    return mjcf_from_model(robot.model, sites, name or robot.name, vis, attachments)
