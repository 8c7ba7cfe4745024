"""Drop-test settings and the thresholds its verdict is judged on.

The soft-body numbers reproduce the paper's rubber drop (Neural Mesh Flow, NeurIPS 2020,
"Soft body simulation": Blender soft body with pull 0.9, push 0.9, bending 10). The paper
gives nothing else, so every other value below is a documented choice, kept in one place so
that a report can quote exactly what it ran.
"""
from dataclasses import asdict, dataclass, field

# The body is scaled uniformly so that its largest extent is this many metres. Soft-body
# springs, gravity and the floor's collision thickness are absolute, so without this the
# same shape modelled in centimetres or in metres would behave differently.
BODY_SIZE_M = 2.0


@dataclass(frozen=True)
class SoftBodyMaterial:
    """Blender `SoftBodySettings` for a rubber-like body."""

    # The paper's three values. Blender applies them per edge, so the body gets stiffer as
    # its edges get shorter at lower vertex counts; `Resolution` exists for that reason.
    pull: float = 0.9
    push: float = 0.9
    bend: float = 10.0
    # Mass of the whole body in kg, spread evenly over its points (Blender's `mass` is per
    # point: body_mass / vertices). The paper gives none. Why not Blender's 1 kg per point:
    # then a body's mass grows with its vertex count while its springs stay per edge (their
    # force is stiffness x strain, whatever the edge's length), so a finer copy of the same
    # shape is a heavier body on the same springs, and its thin walls give: the vase's budget
    # bodies at 1 kg per point squashed through their own wall from 1,985 vertices (min volume
    # 0.34; the reference mesh's at 5,000: -0.32), while the solver was converged there (error
    # limit 0.1 -> 0.001 and 10 -> 100 steps per frame changed the min volume by 0.01). With
    # the point mass at 0.25 kg the same 1,985-vertex body held (0.55; 0.36 kg: 0.49), and the
    # reference mesh's 5,000-vertex body at 0.14 kg kept 0.77 (bench/droptest/RESULTS.md,
    # "Why the fine vase bodies collapsed", 2026-12-22). 400 kg keeps the 400-vertex budget
    # bodies at Blender's 1 kg per point, where every body passed. Measured with it (72 frames):
    # PASS for the UV sphere at 400-5,000 vertices, the reference mesh at 400-10,000 and the
    # reconstruction at 400-2,000 and at its own 2,508; the reconstruction's 5,003- and
    # 9,953-vertex bodies keep their volume (min 0.51 / 0.79) but settle at 0.737 / 0.724 of
    # their rest height (FAIL, limit 0.75): a bending spring spans two edges, so a finer thin
    # wall still folds more easily, which a mass does not make up.
    body_mass: float = 400.0
    # Edge spring damping: Blender's default 0.5 lets the shell ring briefly after impact
    # and then settle, which is how a rubber ball behaves; higher values make it putty.
    damping: float = 0.5
    # `friction` is air drag in Blender, not contact friction: a force per velocity, whatever
    # the point's mass, so it is set per kg of point mass (Blender's default 0.5 at 1 kg).
    # Without that, lighter points fall slower: at 0.1 kg per point and friction 0.5 the vase
    # landed at frame 26 instead of 22.
    air_friction: float = 0.5
    # Quads (a remeshed copy is all quads) need shear springs across their diagonals, or
    # they shear flat; triangles are unaffected.
    use_stiff_quads: bool = True
    shear: float = 1.0
    # Self collision: off by default, as in the paper's settings (which name only pull, push
    # and bending). Decided by measurement (bench/droptest/RESULTS.md, docs/blender.md, 2026-12-22):
    # - Blender gives every vertex a ball of ball_size x its mean edge; where a wall is thinner
    #   than two balls (the shipped vase: walls of about 1% of its size, a fifth of an edge)
    #   the wall's two sides repel each other and the closed shell swells: the vase's budget
    #   bodies at 400 and 1,000 vertices ended at 1.32-1.44 of their rest volume (3 of 4 FAIL);
    #   without it all four pass (the reconstruction at 400 in 72 frames: it bounces once and
    #   is still in the air at frame 48). At Blender's 1 kg per point they failed without it
    #   too from 2,000 vertices (the reconstruction) and 5,000 (the reference mesh): the walls
    #   squashed through each other on impact, which no ball size here prevented; the cause
    #   was the point mass (body_mass above), not the missing self collision.
    # - A ball below the wall (collision_type MANUAL, 0.004 m on the 2 m body) does not hold the
    #   wall either: the reconstruction's 2,000-vertex body squashed to 0.31 of its volume with
    #   it and 0.32 without, at 5x the cost.
    # - Its cost is vertices^2 (every pair tested per force evaluation: about 140 CPU s per
    #   frame at 10,000 vertices at 1 kg per point, hours per drop) against vertices^1.65
    #   without (4.8-10.4 CPU s per frame at 5,000 with the body mass, 21-33 at 10,000), so only
    #   without it does every budget up to 10,000 finish.
    # Kept as an option (the panel's Self Collision, the CLI's --self-collision) for bodies that
    # fold onto themselves, which a closed, intersection-free shell dropped from its own height
    # does not.
    use_self_collision: bool = False
    # Blender's solver (not the paper's material, so chosen by measurement): its adaptive
    # Runge-Kutta step with Blender's error limit 0.1 and at least 10 steps per frame, but up
    # to 3,000 steps instead of Blender's 300. Why: lighter points on the same springs need
    # shorter steps, and at 300 every 5,000- and 10,000-vertex budget body blew up before it
    # landed (frames 2-4, 0.04-0.08 kg per point); with 3,000 the 5,003-vertex vase body fell
    # intact. Where 300 steps suffice the solver takes no more (the cap is a cap). A tighter
    # error limit changed nothing at 1 kg per point (0.1 -> 0.001: min volume 0.34 -> 0.34).
    error_threshold: float = 0.1
    step_min: int = 10
    step_max: int = 3000
    ball_size: float = 0.49
    ball_stiff: float = 1.0
    ball_damp: float = 0.5


@dataclass(frozen=True)
class FloorMaterial:
    """Blender `CollisionSettings` of the floor plane."""

    # 0.3 (Blender's default is 0.1): a rubber ball dropped from its own height bounces
    # visibly about once and then settles within the default frame range, so "comes to
    # rest" is measurable. At 0.1 a 162-vertex sphere still bounces at 28% after 3 s.
    damping: float = 0.3
    # Blender's defaults: the body stops 0.02 m above the plane (1% of BODY_SIZE_M).
    thickness_outer: float = 0.02
    thickness_inner: float = 0.2
    friction: float = 5.0


@dataclass(frozen=True)
class Thresholds:
    """Pass/fail limits. Lengths are fractions of the body's largest rest extent."""

    # Deepest vertex below the floor plane. A well-formed 162-vertex sphere dips to about
    # 5% of its size on impact (Blender has no continuous collision); 10% leaves margin.
    max_penetration: float = 0.10
    # Smallest enclosed volume over the run, as a fraction of the rest volume. A closed
    # shell keeps most of its volume; a body that collapses or turns inside out does not.
    min_volume_ratio: float = 0.5
    # Volume and height once the run ends: a healthy body recovers its shape.
    final_volume_ratio_low: float = 0.8
    final_volume_ratio_high: float = 1.25
    # Height extent over the rest height extent. Rubber squashes on impact and recovers.
    min_squash_ratio: float = 0.5
    final_squash_ratio: float = 0.75
    # Longest edge over its rest length, over all frames. Springs at pull 0.9 keep edges
    # within a few percent; 2x means the shell tore or a vertex was flung away.
    max_edge_stretch: float = 2.0
    # Highest bounce of the lowest point, as a fraction of the drop height. Rubber returns
    # a fraction of its drop; more than this is the "over-bounciness" the paper notes for
    # non-manifold meshes.
    max_bounce_ratio: float = 0.9
    # NaN coordinates, or a body whose bounding box grows beyond this multiple of its
    # rest size, counts as an explosion.
    explosion_extent_factor: float = 4.0
    # Comes to rest (reported, not required): every vertex moves slower than this
    # (body sizes per second) over the last `rest_window_frames` frames. A settled shell
    # still quivers at a few hundredths of its size per second.
    rest_speed: float = 0.1
    rest_window_frames: int = 6
    # The lowest point is in contact when it is this close to the floor (fractions of the
    # size): the collision thickness plus a small tolerance.
    contact_height: float = 0.02
    # A rise of the lowest point above `contact_height` by at least this much counts as a
    # bounce; smaller jitter while resting does not.
    min_bounce_height: float = 0.01


@dataclass(frozen=True)
class Resolution:
    """Which mesh the test drops: the copy as it is, or an even remesh at a vertex budget
    (scene.remesh_to_budget: voxel, or the certified surface remesh where voxels break it)."""

    # 'ORIGINAL' or 'VERTEX_BUDGET'.
    mode: str = "ORIGINAL"
    # Target vertex count for 'VERTEX_BUDGET'; the remesh lands within a few percent.
    vertex_budget: int = 2000



@dataclass(frozen=True)
class DropTestSettings:
    # 72 frames at 24 fps = 3 s: a 1-size drop lands at frame ~20 and has time to settle.
    frame_count: int = 72
    fps: int = 24
    # Height of the body's lowest point above the floor, in body sizes (the paper's videos
    # drop objects from roughly their own height).
    drop_height: float = 1.0
    # Blender's soft body costs about 0.3-0.6 CPU s per frame at 1,000 vertices without self
    # collision, growing as vertices^1.65, and with the square of the count with it (5 s per
    # frame at 2,562, cost.py):
    # above this many vertices a drop takes hours, so the test asks for a vertex budget instead
    # of freezing Blender.
    max_body_vertices: int = 50_000
    material: SoftBodyMaterial = field(default_factory=SoftBodyMaterial)
    floor: FloorMaterial = field(default_factory=FloorMaterial)
    thresholds: Thresholds = field(default_factory=Thresholds)
    resolution: Resolution = field(default_factory=Resolution)

    def validate(self):
        """Raise ValueError naming the first setting out of range."""
        if self.frame_count < 2:
            raise ValueError(f"frame count must be at least 2, got {self.frame_count}")
        if self.fps < 1:
            raise ValueError(f"fps must be positive, got {self.fps}")
        if not self.drop_height > 0.0:
            raise ValueError(f"drop height must be positive, got {self.drop_height}")
        if not self.material.body_mass > 0.0:
            raise ValueError(f"body mass must be positive, got {self.material.body_mass}")
        if self.resolution.mode not in ("ORIGINAL", "VERTEX_BUDGET"):
            raise ValueError(f"resolution mode must be ORIGINAL or VERTEX_BUDGET, got {self.resolution.mode!r}")
        if self.resolution.mode == "VERTEX_BUDGET" and not 50 <= self.resolution.vertex_budget <= self.max_body_vertices:
            raise ValueError(f"vertex budget must be between 50 and {self.max_body_vertices}, got {self.resolution.vertex_budget}")

    def to_dict(self):
        return asdict(self)
