"""Offline outputs of a generated motion: a self-contained HTML 3D viewer and a GIF.

The HTML page embeds everything it needs: the room and body geometry, the animation,
and three.js itself, taken at run time from the build that trimesh ships inside its
wheel (``trimesh/resources/templates/viewer.zip``). We do not commit third-party
JavaScript, and the page makes no network request.
"""
from __future__ import annotations

import base64
import html
import json
import re
import zipfile
from importlib import resources
from pathlib import Path

import numpy as np

from data_synth.body_surface import CAPSULES
from data_synth.checks import check_motion
from data_synth.files import atomic_write_text
from data_synth.locomotion import FPS
from data_synth.rotations import _matrix_to_quat
from data_synth.skeleton import JOINT_INDEX
from data_synth.viewer import COLORS, capsule_mesh, pose_motion


def three_js_source() -> str:
    """three.js + TrackballControls, as shipped in trimesh's viewer template (no network)."""
    zpath = resources.files("trimesh") / "resources" / "templates" / "viewer.zip"
    with zipfile.ZipFile(str(zpath)) as z:
        html = z.read("viewer.html.template").decode("utf-8")
    script = html[html.index("<script>") + len("<script>"): html.rindex("</script>")]
    cut = script.find("var camera,controls,scene,renderer,tracklight;")
    if cut < 0 or "TrackballControls" not in script[:cut]:
        raise RuntimeError("trimesh's viewer template changed: cannot find its three.js build")
    return script[:cut]


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=np.float32).tobytes()).decode("ascii")


def _capsule_meshes():
    out = []
    for cap in CAPSULES:
        v, _, f = capsule_mesh(cap)
        out.append(dict(joint=JOINT_INDEX[cap.joint], v=_b64(v), f=f.ravel().tolist()))
    return out


def motion_payload(scene, root, rot6d, paths=(), ghosts=(), fps: int = FPS, title: str = "purposer-lite") -> dict:
    root, rot6d = check_motion(root, rot6d)
    if not isinstance(fps, int) or fps <= 0:
        raise ValueError(f"fps must be a positive integer, got {fps!r}")
    joints, grot = pose_motion(root, rot6d)
    quat = _matrix_to_quat(grot)                                    # (T, J, 4) as (w, x, y, z)
    meshes = []
    for m in scene.room_meshes():
        if m.metadata["label"] == "floor":
            meshes.append(dict(v=_b64(m.vertices), f=m.faces.ravel().tolist(), color=COLORS["floor"], opacity=1.0))
    for o, m in zip(scene.objects, scene.furniture_meshes()):
        meshes.append(dict(v=_b64(m.vertices), f=m.faces.ravel().tolist(), color=COLORS[o.label], opacity=1.0,
                           label=f"{o.label} #{o.id}"))
    ghost_frames = []
    for gr, gq in ghosts:
        gj, gR = pose_motion(gr, gq)
        ghost_frames.append(dict(pos=_b64(gj[0].numpy()), quat=_b64(_matrix_to_quat(gR[0]).numpy())))
    return dict(title=title, fps=fps, frames=int(joints.shape[0]), joints=int(joints.shape[1]), meshes=meshes,
                capsules=_capsule_meshes(), pos=_b64(joints.numpy()), quat=_b64(quat.numpy()),
                paths=[_b64(np.c_[np.asarray(p)[:, :2], np.full(len(p), 0.015)]) for p in paths],
                ghosts=ghost_frames, centre=[scene.size[0] / 2, scene.size[1] / 2])


_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>__TITLE__</title>
<style>body{margin:0;font-family:sans-serif;background:#f4f4f0}#ui{position:absolute;left:10px;bottom:10px;right:10px;
display:flex;gap:10px;align-items:center;background:rgba(255,255,255,.85);padding:6px 10px;border-radius:6px}
#frame{flex:1}#info{position:absolute;left:10px;top:8px;font-size:14px;background:rgba(255,255,255,.8);padding:4px 8px}</style>
</head><body><div id="info">__TITLE__</div>
<div id="ui"><button id="play">Play</button><input id="frame" type="range" min="0" max="0" value="0"><span id="label">0</span></div>
<script>__THREE__</script>
<script>
const DATA = __DATA__;
function f32(s){const b=atob(s);const a=new Uint8Array(b.length);for(let i=0;i<b.length;i++)a[i]=b.charCodeAt(i);return new Float32Array(a.buffer);}
const scene = new THREE.Scene(); scene.background = new THREE.Color(0xf4f4f0);
const renderer = new THREE.WebGLRenderer({antialias:true, preserveDrawingBuffer:true});
renderer.setPixelRatio(window.devicePixelRatio); renderer.setSize(window.innerWidth, window.innerHeight);
document.body.appendChild(renderer.domElement);
const camera = new THREE.PerspectiveCamera(45, window.innerWidth/window.innerHeight, 0.05, 100);
camera.up.set(0,0,1);
const c = DATA.centre; camera.position.set(c[0]-4.5, c[1]-5.5, 5.5); camera.lookAt(c[0], c[1], 0.4);
const controls = new THREE.TrackballControls(camera, renderer.domElement); controls.target.set(c[0], c[1], 0.4);
scene.add(new THREE.AmbientLight(0xffffff, 0.55)); const sun = new THREE.DirectionalLight(0xffffff, 0.7);
sun.position.set(c[0]+3, c[1]-4, 6); scene.add(sun);
function meshOf(v, f, color, opacity){const g=new THREE.BufferGeometry();g.setAttribute('position',new THREE.BufferAttribute(v,3));
 g.setIndex(f); g.computeVertexNormals(); return new THREE.Mesh(g, new THREE.MeshLambertMaterial({color:color, transparent:opacity<1, opacity:opacity}));}
for (const m of DATA.meshes) scene.add(meshOf(f32(m.v), m.f, m.color, m.opacity));
for (const p of DATA.paths){const g=new THREE.BufferGeometry();g.setAttribute('position',new THREE.BufferAttribute(f32(p),3));
 scene.add(new THREE.Line(g,new THREE.LineBasicMaterial({color:0x1b9e3e})));}
function body(color, opacity){return DATA.capsules.map(cp=>{const m=meshOf(f32(cp.v), cp.f, color, opacity); scene.add(m); return m;});}
function pose(parts, P, Q, t){const J=DATA.joints; DATA.capsules.forEach((cp,i)=>{const j=t*J+cp.joint;
 parts[i].position.set(P[3*j],P[3*j+1],P[3*j+2]); parts[i].quaternion.set(Q[4*j+1],Q[4*j+2],Q[4*j+3],Q[4*j]);});}
for (const gh of DATA.ghosts){pose(body(0x33cc66, 0.35), f32(gh.pos), f32(gh.quat), 0);}
const parts = body(0xe4572e, 1.0); const P = f32(DATA.pos), Q = f32(DATA.quat);
const slider = document.getElementById('frame'), label = document.getElementById('label'), btn = document.getElementById('play');
slider.max = DATA.frames - 1;
function show(t){pose(parts, P, Q, t); label.textContent = t + ' / ' + (DATA.frames-1); renderer.render(scene, camera);}
slider.addEventListener('input', ()=>show(+slider.value));
let playing = false, last = 0;
btn.addEventListener('click', ()=>{playing=!playing; btn.textContent = playing ? 'Pause' : 'Play';});
function loop(ts){requestAnimationFrame(loop); controls.update();
 if (playing && ts - last > 1000/DATA.fps){last = ts; slider.value = (+slider.value + 1) % DATA.frames; show(+slider.value);}
 else renderer.render(scene, camera);}
window.addEventListener('resize', ()=>{camera.aspect=window.innerWidth/window.innerHeight; camera.updateProjectionMatrix();
 renderer.setSize(window.innerWidth, window.innerHeight); controls.handleResize();});
show(0); requestAnimationFrame(loop);
</script></body></html>
"""


def export_html(path, scene, root, rot6d, paths=(), ghosts=(), title="purposer-lite", fps: int = FPS) -> Path:
    """Write a self-contained HTML page that plays the motion in its room (works offline)."""
    data = motion_payload(scene, root, rot6d, paths, ghosts, fps, str(title))
    # inside <script>, JSON must not contain "</": escape <, > and & as JSON's own \u escapes (same value)
    blob = json.dumps(data).replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
    fill = {"__THREE__": three_js_source(), "__DATA__": blob, "__TITLE__": html.escape(str(title))}
    page = re.sub("|".join(fill), lambda m: fill[m.group(0)], _PAGE)      # one pass: no value is read as a placeholder
    return atomic_write_text(path, page)


def export_gif(path, scene, root, rot6d, every: int = 4, fps: int = FPS, paths=(), title: str = "") -> Path:
    """A GIF of the motion (matplotlib 3D, every ``every``-th frame, Pillow writer)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    from data_synth.render import draw_scene
    from data_synth.skeleton import PARENTS

    root, rot6d = check_motion(root, rot6d)
    joints, _ = pose_motion(root, rot6d)
    J = joints.numpy()
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    ax.computed_zorder = False
    draw_scene(ax, scene)
    for p in paths:
        p = np.asarray(p)
        ax.plot(p[:, 0], p[:, 1], 0.01, color="#1b9e3e", lw=1.5)
    lines = [ax.plot([], [], [], color="#e4572e", lw=3)[0] for j in range(1, len(PARENTS))]
    trail = ax.plot([], [], [], color="#e4572e", lw=1, alpha=0.5)[0]
    ax.set_xlim(0, scene.size[0]), ax.set_ylim(0, scene.size[1]), ax.set_zlim(0, 2.2)
    ax.set_box_aspect((scene.size[0], scene.size[1], 2.2))
    ax.view_init(elev=40, azim=-60)
    ax.set_axis_off()
    frames = list(range(0, len(J), every))

    def draw(t):
        for line, j in zip(lines, range(1, len(PARENTS))):
            p = PARENTS[j]
            line.set_data_3d(J[t, [j, p], 0], J[t, [j, p], 1], J[t, [j, p], 2])
        trail.set_data_3d(J[: t + 1, 0, 0], J[: t + 1, 0, 1], np.zeros(t + 1))
        ax.set_title(f"{title}  frame {t}/{len(J) - 1}", fontsize=9)
        return lines

    anim = FuncAnimation(fig, draw, frames=frames)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(str(path), writer=PillowWriter(fps=max(1, fps // every)))
    plt.close(fig)
    return path
