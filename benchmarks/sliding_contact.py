"""The sliding-contact chatter of MuJoCo's soft friction, and the setting that removes it.

A 5 kg sphere on three slide joints is pressed onto a flat box with 41.1 N (the seed's
steady table force) and dragged along y by a spring-damper (Kp 2500 N/m, Kv 55 N·s/m,
the seed's table gains). Static, or sliding without friction, the normal force is
constant; sliding with friction, the contact opens and closes and the force chatters.
The arm is not involved: this is MuJoCo's soft contact. An elliptic cone whose
friction has softer dynamics of its own (``--cone elliptic --solreffriction 0.1``) slides
steadily; ``jtservo.sim.scenes.TableScene`` uses that. Prints measured figures only.

    python benchmarks/sliding_contact.py [--speed 0.04] [--friction 0.3] [--cone elliptic]
        [--solreffriction 0.1]
"""

from __future__ import annotations

import argparse
import json

import mujoco
import numpy as np

LOAD_N = 41.1
MASS_KG = 5.0
STEP_S = 0.0005


def run(
    speed: float,
    friction: float,
    cone: str,
    solref: float,
    duration: float,
    solreffriction: float = 0.0,
) -> dict:
    # With solreffriction, the contact is an explicit pair that sets the friction's own
    # reference dynamics (MuJoCo uses it with elliptic cones), as TableScene does.
    pair = solreffriction > 0 and friction > 0
    contact = (
        f'<contact><pair geom1="tool" geom2="table" condim="3" '
        f'friction="{friction} {friction} 0.005 0.0001 0.0001" solref="{solref} 1" '
        f'solreffriction="{solreffriction} 1"/></contact>'
        if pair
        else ""
    )
    xml = f"""
<mujoco><option timestep="{STEP_S}" cone="{cone}"/>
<worldbody>
 <geom name="table" type="box" size="0.5 0.5 0.05" pos="0 0 -0.05"
       friction="{friction} 0.005 0.0001" solref="{solref} 1" priority="1"
       condim="{3 if friction > 0 else 1}"/>
 <body name="tool" pos="0 0 0.04">
  <joint type="slide" axis="1 0 0"/><joint type="slide" axis="0 1 0"/>
  <joint type="slide" axis="0 0 1"/>
  <geom name="tool" type="sphere" size="0.04" mass="{MASS_KG}"
        contype="{0 if pair else 1}" conaffinity="{0 if pair else 1}"/>
 </body>
</worldbody>{contact}</mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    fz, open_steps = [], 0
    c = np.zeros(6)
    n = round(duration / STEP_S)
    for k in range(n):
        t = k * STEP_S
        moving = t > 0.5
        y_d = speed * max(t - 0.5, 0.0)
        d.qfrc_applied[0] = -2500.0 * d.qpos[0] - 55.0 * d.qvel[0]
        d.qfrc_applied[1] = 2500.0 * (y_d - d.qpos[1]) + 55.0 * (speed * moving - d.qvel[1])
        d.qfrc_applied[2] = -LOAD_N - 20.0 * d.qvel[2] + MASS_KG * 9.81
        mujoco.mj_step(m, d)
        if t > 1.0:
            total = 0.0
            for i in range(d.ncon):
                mujoco.mj_contactForce(m, d, i, c)
                total += c[0]
            fz.append(total)
            open_steps += d.ncon == 0
    f = np.asarray(fz)
    return {
        "speed_m_s": speed,
        "friction": friction,
        "cone": cone,
        "solref_s": solref,
        "solreffriction_s": solreffriction,
        "normal_force_mean_n": float(f.mean()),
        "normal_force_std_n": float(f.std()),
        "open_fraction": open_steps / len(f),
        "mujoco": mujoco.__version__,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed", type=float, nargs="+", default=[0.0, 0.004, 0.04])
    ap.add_argument("--friction", type=float, nargs="+", default=[0.0, 0.3])
    ap.add_argument("--cone", choices=["pyramidal", "elliptic"], default="pyramidal")
    ap.add_argument("--solref", type=float, default=0.002)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument(
        "--solreffriction",
        type=float,
        default=0.0,
        help="friction time constant, s (elliptic cone; 0: as the normal)",
    )
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows = [
        run(v, mu, a.cone, a.solref, a.duration, a.solreffriction)
        for mu in a.friction
        for v in a.speed
    ]
    if a.json:
        print(json.dumps(rows, indent=2))
        return
    print(
        f"MuJoCo {rows[0]['mujoco']}, {a.cone} cone, solref {a.solref} s, "
        f"solreffriction {a.solreffriction or 'as solref'}"
    )
    print(" friction  speed m/s  normal force mean ± std (N)  contact open")
    for r in rows:
        mean, std = r["normal_force_mean_n"], r["normal_force_std_n"]
        print(
            f"  {r['friction']:5.2f}    {r['speed_m_s']:6.3f}      {mean:6.2f} ± {std:6.2f}"
            f"            {100 * r['open_fraction']:5.1f} %"
        )


if __name__ == "__main__":
    main()
