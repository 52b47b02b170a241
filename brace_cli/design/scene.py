"""Scene -> System: DoFs and energy terms only for the components a scene lists.

The trunk gives the DoF groups of its bones (rigid bodies) and its free tissue nodes, and the
terms tissue, joints and loads; the brace, when the scene has one, is a mapped body (its 7 DoFs
and the quantities it carries, brace/kinematics.BraceMap: the strap ends and each half's frame)
plus its terms contact (the skin against the halves' smooth inner surfaces, fitted once here),
strap and regularisation (design/terms.py). The design p is the System's parameters.
"""
import numpy as np

from brace_cli.anatomy.trunk import tet_lame
from brace_cli.brace.design_map import DesignInterpolation
from brace_cli.brace.geometry import regularization_stiffness, resolve_brace_config
from brace_cli.brace.kinematics import BraceMap
from brace_cli.brace.surface import fit_reference_shell
from brace_cli.design.metrics import SpineMeasures
from brace_cli.design.terms import ContactTerm, JointTerm, LoadTerm, PadTerm, RegTerm, StrapTerm, TissueTerm
from brace_cli.errors import ConfigError
from brace_cli.mechanics.energies.gap_contact import triangle_rule
from brace_cli.mechanics.layout import FreeNodes, Layout, MappedBody, RigidBodies, State
from brace_cli.mechanics.quantities import Quantities
from brace_cli.mechanics.system import System


class Model:
    """The scene's System plus everything needed to read results back out.

    Attributes: system, layout, Q; trunk, cfg, with_tissue, with_brace; q_sup, q_inf (the
    endplate directions of the spine's vertebrae); spine (design/metrics.SpineMeasures, None for a
    scene without the whole spine and the pelvis); with a brace (else None): brace (its stage-file
    dict), brace_map, interpolation (the design's `DesignInterpolation`), contact and strap (its
    terms); source: the file the model was read from, for messages (set by the reader; None).
    `pads`: (nodes (k,), force magnitudes (k,), aim points (k,3)) of skin pads on tissue nodes
    (design/terms.PadTerm; None: none).
    """

    def __init__(self, trunk, cfg, brace=None, design=None, source=None, pads=None):
        comps = cfg["scene"]["components"]
        self.trunk, self.cfg = trunk, cfg
        self.brace = self.brace_map = self.interpolation = self.surface = self.contact = self.strap = None
        self.source = source
        t0, R0 = trunk.rest_translation, trunk.rest_rotation
        self.with_tissue = "tissue" in comps and len(trunk.tets) > 0
        self.with_brace = brace is not None and "brace" in comps
        nodes = trunk.nodes if self.with_tissue else np.zeros((0, 3))
        node_bone = np.asarray(trunk.attached_bone if self.with_tissue else np.zeros(0, int))
        node_local = np.zeros_like(nodes)
        att = node_bone >= 0
        node_local[att] = np.einsum("nji,nj->ni", R0[node_bone[att]], nodes[att] - t0[node_bone[att]])
        self.node_bone, self.node_local = node_bone, node_local
        groups = [RigidBodies(~np.asarray(trunk.fixed, bool)), FreeNodes(node_bone < 0)]
        if self.with_brace:
            self.brace = brace
            self.interpolation = DesignInterpolation(brace["heights"], cfg["design"]["interpolation"])
            self.surface = self._surface(brace, cfg["contact"])
            self.brace_map = self._brace_map(brace, design, self.interpolation, self.surface.center_z)
            groups.insert(0, MappedBody(self.brace_map))
        layout = Layout(groups)
        Q = Quantities(layout)
        node_q = Q.add_nodes(node_bone, node_local)
        terms = []
        if self.with_tissue:
            terms.append(TissueTerm(node_q, nodes, trunk.tets, *tet_lame(trunk)))
        terms.append(JointTerm(Q, trunk, t0, R0))
        loads = cfg["scene"]["loads"] or []
        if loads:
            bones = [self._bone(l.get("bone")) for l in loads]
            terms.append(LoadTerm(Q, bones, [l.get("force_N", [0, 0, 0]) for l in loads],
                                  [l.get("moment_Nm", [0, 0, 0]) for l in loads], R0))
        if pads is not None and self.with_tissue:  # skin pads: (nodes, magnitudes, aim points)
            terms.append(PadTerm(node_q, *pads, nodes[pads[0]]))
        spine = np.asarray(trunk.spine_bone_index)
        self.q_sup = Q.add_bone(spine, trunk.endplate_sup, vector=True)
        self.q_inf = Q.add_bone(spine, trunk.endplate_inf, vector=True)
        if self.with_brace:
            terms += self._brace_terms(Q, layout, node_q)
        self.spine = SpineMeasures.of(Q, trunk)  # the clinical measures' quantities (design/metrics.py)
        Q.finalize()
        self.layout, self.Q = layout, Q
        self.system = System(layout, Q, terms, node_bone, node_local)

    @staticmethod
    def _brace_map(brace, design, interpolation, center_z):
        """The brace's quantities: the strap ends (left, right), then the halves' frames."""
        ns = len(brace["strap_left"])
        ref = np.vstack([brace["strap_left"], brace["strap_right"]])
        half = np.concatenate([np.zeros(ns, int), np.ones(ns, int)])
        p = brace["design_initial"] if design is None else design
        return BraceMap(ref, half, brace["heights"], brace["center_x"], brace["hinge_point"], p, interpolation,
                        center_z)

    def _surface(self, brace, c):
        """The halves' smooth inner surface, fitted once to the reference shell."""
        fades = {k: c[k] for k in ("rim_fade_m", "front_fade_m", "seam_blend_m")}
        try:
            return fit_reference_shell(brace["vertices"], brace["half"], brace["center_x"], brace["faces"], fades)
        except ValueError as exc:
            raise ConfigError(self.source or "brace", "/brace/vertices", str(exc)) from None

    def _brace_terms(self, Q, layout, node_q):
        """The brace's quantities, and its terms: contact (the skin nodes against the halves'
        frames), strap, regularisation."""
        brace, cfg, bm = self.brace, self.cfg, self.brace_map
        ns = len(brace["strap_left"])
        bq = Q.add_mapped()
        c = cfg["contact"]
        try:
            triangle_rule(c["quadrature_points"])
        except ValueError as exc:
            raise ConfigError("pipeline", "contact.quadrature_points", str(exc)) from None
        self.contact = ContactTerm(node_q, self.trunk.skin_vertices, self.trunk.skin_faces, bq[bm.frame_index],
                                   self.surface, self.interpolation, brace["hinge_point"], bm.p,
                                   c["k_contact_N_per_m3"], c["smoothing_m"], c["quadrature_points"])
        bcfg = resolve_brace_config(cfg["brace"] or {})
        self.strap = StrapTerm(bq[:ns], bq[ns:2 * ns], bcfg["k_strap_N_per_m"])
        return [self.contact, self.strap, RegTerm(regularization_stiffness(bcfg), layout.mapped_dofs)]

    def _bone(self, name):
        if name not in self.trunk.bone_names:
            raise ConfigError("pipeline", "scene.loads.bone", f"unknown bone {name!r}")
        return self.trunk.bone_names.index(name)

    def rest_state(self):
        t = self.trunk
        nodes = t.nodes if self.with_tissue else np.zeros((0, 3))
        return State(np.zeros(self.layout.n_mapped), t.rest_translation.copy(),
                     t.rest_rotation.copy(), nodes.copy())

    def rest_measures(self):
        """The spine measures (rad, m) of the rest state ({} without `spine`)."""
        return {} if self.spine is None else self.spine.values(self.Q.values(self.rest_state()))

    def set_design(self, p):
        """Move the brace (and every term) to design p."""
        self.system.set_parameters(p)
