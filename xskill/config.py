"""Profiles: every parameter of every stage, validated on load.

A profile is a YAML file in `pipeline/` (or any path). It may start with `extends: <profile>` to
inherit another profile and override a few keys. Unknown keys and wrong types are errors that name
the file, the dotted key, the closest valid key and the expected type; `--set key=value` goes
through exactly the same validation.
"""

from __future__ import annotations

import difflib
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    NonNegativeInt,
    PositiveFloat,
    PositiveInt,
    ValidationError,
    model_validator,
)

REPO_ROOT = Path(__file__).resolve().parents[1]
PROFILE_DIR = REPO_ROOT / "pipeline"
DEFAULT_PROFILE = "tiny"

# The kinds of phase the scripted operator's motions have (xskill/sim/skills.py: "kettle:reach").
OperatorPhase = Literal["reach", "approach", "grasp", "pull", "push", "turn", "lift", "carry", "place", "release"]
TaskName = Literal[
    "microwave", "kettle", "light_switch", "slide_cabinet", "hinge_cabinet", "bottom_burner", "top_burner"
]


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class EngineParams(Section):
    workers: int = Field(2, ge=1, description="processes for per-episode work (CPUs of a local Ray)")
    executor: Literal["local", "threads", "ray"] = Field(
        "local", description="where per-episode work runs: local processes, threads, or Ray tasks (pip install -e '.[ray]')"
    )
    ray_address: str | None = Field(None, description="a Ray cluster's address, e.g. ray://head:10001 (None: start a local Ray)")
    processes: int = Field(1, ge=1, description="data-parallel training processes on this machine (gloo on CPU, NCCL: one GPU each)")
    device: Literal["auto", "cpu", "cuda"] = "auto"


class CameraParams(Section):
    distance: float = 2.2
    azimuth: float = 70.0
    elevation: float = -35.0
    lookat: tuple[float, float, float] = (-0.2, 0.5, 2.0)


class SimParams(Section):
    render_size: int = Field(128, ge=16, description="square offscreen render in pixels (paper: 384)")
    max_steps: int = Field(280, ge=1, description="control steps per episode at 12.5 Hz")
    init_noise: float = Field(0.01, ge=0.0, description="std of the joint noise added at reset")
    camera: CameraParams = CameraParams()


class CollectParams(Section):
    enabled: bool = True
    train_episodes: int = Field(12, ge=1)
    prompt_episodes: int = Field(2, ge=0, description="prompt demos per validation and per test order")
    tasks_per_episode: int = Field(4, ge=1, le=7)
    order_sampler: Literal["random", "even_transitions"] = Field(
        "random", description="how training orders are drawn: uniformly, or each the least-demonstrated of 32 draws by "
        "its transitions (done, next), so every pair is demonstrated about equally often")
    held_out_orders: list[list[TaskName]] = Field(
        [["microwave", "kettle", "light_switch", "slide_cabinet"]],
        description="the test orders: evaluate and `xskill report` score them; never trained on, never tuned on")
    validation_orders: list[list[TaskName]] = Field(
        [], description="orders for choosing settings (the labs, the in-training closed-loop checks); never trained on")
    max_attempts_per_episode: int = Field(5, ge=1, description="retries before an episode slot is given up")
    stuck_steps: int = Field(40, ge=5, description="abort an attempt after this many steps without progress")
    speed_variation: float = Field(0.2, ge=0.0, lt=1.0, description="operator speed +- this fraction")
    action_noise: float = Field(
        0.0, ge=0.0, description="rad, std of a slowly varying offset on the executed arm targets of training "
        "demonstrations, not recorded (DART: the log shows the corrections a policy needs off the path)"
    )
    action_noise_phases: list[OperatorPhase] = Field(
        ["reach"], min_length=1, description="the kinds of operator phase the action noise acts in (reach: free motion "
        "towards a handle; pull: a grasped door's swing); elsewhere it fades within a few steps")
    jpeg_quality: int = Field(90, ge=10, le=100)


class TopicMap(Section):
    """Topic names in a teleop log; a lab whose rig names them differently overrides them here."""

    image: str = "/camera/front/image"
    joint_state: str = "/robot/joint_state"
    action: str = "/robot/action"
    events: str = "/task/events"
    sim_state: str = "/sim/state"


class LeRobotMap(Section):
    """Which features of a LeRobot dataset are which xskill keys (docs/data-formats.md)."""

    camera: str = Field("observation.images.front", description="the video feature the skill encoder sees")
    qpos: str = Field("observation.state", description="joint positions (robot datasets)")
    action: str = "action"
    qvel: str | None = Field("observation.velocity", description="joint velocities; absent: differences of qpos")
    sim_state: str | None = Field(None, description="the simulated kitchen's full state, where the data came from it")
    embodiment: str = Field("robot", description="robot: camera, qpos and action are read; any other: the camera only")


class IngestParams(Section):
    teleop: list[str] = Field([], description="extra .mcap files or folders")
    videos: list[str] = Field([], description="extra video files or folders")
    lerobot: list[str] = Field([], description="LeRobot dataset folders (v2.1 or v3.0 layout)")
    lerobot_features: LeRobotMap = LeRobotMap()
    video_embodiment: str = "human"
    render_sphere: bool = Field(True, description="re-render sim logs as the sphere agent (human side)")
    max_resolution: int | None = Field(None, ge=16, description="cap on the longer image side while decoding")
    fps: float | None = Field(
        None, gt=0, description="rate every episode of a store is resampled to (None: each store takes its first episode's)"
    )
    frame_size: tuple[PositiveInt, PositiveInt] | None = Field(
        None, description="(height, width) of stored frames (None: each store takes its first episode's)"
    )
    fit: Literal["pad", "crop"] = Field(
        "pad", description="how a frame of another aspect ratio fits frame_size: black bars or a centre crop"
    )
    skip_bad: bool = False
    topics: TopicMap = TopicMap()


class AugmentParams(Section):
    fps: float | None = Field(None, gt=0, description="training frame rate (None: the source rate)")
    size: int = Field(124, ge=16, description="stored training frame side before the random crop")
    crop: int = Field(112, ge=16, description="random crop side seen by the encoder")
    jitter: tuple[float, float, float, float] = (0.4, 0.4, 0.1, 0.1)
    jitter_p: float = Field(0.8, ge=0, le=1)
    grayscale_p: float = Field(0.2, ge=0, le=1)
    blur_kernel: int = Field(11, ge=1)
    blur_sigma: tuple[float, float] = (1.0, 2.0)
    blur_p: float = Field(0.2, ge=0, le=1)
    preview_clips: int = Field(6, ge=1)


class SkillParams(Section):
    """Skill discovery (paper Table 4; the authors' code where it differs, see README, "Deviations")."""

    frames_per_video: int = Field(100, ge=2, description="frames sampled (sorted) per video per iteration")
    clip_len: int = Field(8, ge=2)
    clip_frames: Literal["all", "first_last"] = Field(
        "first_last", description="which frames of a clip reach the transformer"
    )
    clip_input: Literal["frames", "frames+motion", "motion"] = Field(
        "frames",
        description="what the transformer reads of a clip: its frames, those and the difference of its last and first "
        "frame, or only that difference (not in the paper; see docs/lab/skill-lab.md)",
    )
    width: int = Field(256, ge=8, description="frame feature width = transformer width = z size")
    layers: int = Field(8, ge=1)
    heads: int = Field(4, ge=1)
    ff: int = Field(512, ge=8)
    prototypes: int = Field(128, ge=2, description="K")
    freeze_prototypes_iters: int = Field(3, ge=0)
    sinkhorn_iters: int = Field(3, ge=1)
    sinkhorn_eps: float = Field(0.03, gt=0)
    temperature: float = Field(0.1, gt=0)
    center_per_embodiment: bool = Field(
        False, description="subtract each embodiment's mean z before scoring (not in the paper; see docs/lab/skill-lab.md)"
    )
    embodiment_adversary: float = Field(
        0.0, ge=0,
        description="weight of the reversed gradient from an embodiment classifier on z (0: none; not in the paper; see docs/lab/skill-lab.md)",
    )
    swav_coef: float = 0.5
    tcn_coef: float = 1.0
    tcn_pos_window: int = Field(4, ge=1)
    tcn_neg_window: int = Field(12, ge=1)
    tcn_negatives: int = Field(16, ge=1)
    tcn_temperature: float = Field(0.1, gt=0)
    batch_videos: int = Field(16, ge=1, description="videos per optimisation batch (one embodiment)")
    iterations: int = Field(100, ge=1, description="passes over the videos (the paper's epochs)")
    lr: float = Field(1e-4, gt=0)
    warmup_steps: int = Field(0, ge=0, description="linear learning-rate warm-up (a fresh encoder collapses at a high lr)")
    checkpoint_every: int = Field(50, ge=1, description="optimizer steps between checkpoints")
    eval_every: int = Field(0, ge=0, description="optimizer steps between alignment checks during training (0: none)")
    eval_episodes: int = Field(8, ge=1, description="labelled episodes per embodiment in an alignment check")
    eval_stride: int = Field(4, ge=1, description="every n-th frame of those episodes is embedded for the check")
    embed_batch: int = Field(128, ge=1, description="clips per forward pass when embedding")
    retrieval_queries: int = Field(5000, ge=1, description="human frames sampled for the retrieval metric")


# The image path of an 'image+proprio' encoder, shared by the policy and SAT.
ImageEncoder = Annotated[Literal["resnet18", "conv3"], Field(
    description="image network (image+proprio): ResNet18 (the paper's) or the skill encoder's three-layer CNN (~3 MMAC "
    "a 64 px frame against ~0.45 GMAC for ResNet18 at 112 px: a CPU can train it)")]
# SAT may also read the camera through the skill encoder's own frame CNN, trained by skill-embed on
# both embodiments' frames and frozen: no image network to train.
SatImageEncoder = Annotated[Literal["resnet18", "conv3", "skill"], Field(
    description="image network (image+proprio): ResNet18 (the paper's), the skill encoder's three-layer CNN trained "
    "from scratch (conv3), or that CNN with skill-embed's trained weights, frozen (skill; image_feature must be "
    "skill.width)")]
ImageShift = Annotated[int, Field(
    ge=0, description="pixels of random shift on training images (padded by replicating the edge, cropped back at a "
    "random offset: diffusion_policy's crop recipe); 0: none")]


class SatParams(Section):
    """Skill Alignment Transformer."""

    obs: Literal["state", "image+proprio"] = Field("state", description="what the state encoder sees")
    image_feature: int = Field(64, ge=1, description="state feature width (the image network's output for images)")
    image_encoder: SatImageEncoder = "resnet18"
    image_shift: ImageShift = 0
    tokens: int = Field(100, ge=1, description="N_SAT skill tokens per demonstration")
    layout: Literal["joint", "cross"] = Field(
        "joint", description="joint: state and skill tokens in one transformer (the paper's); cross: the demo "
        "encoded once, the state reads it by cross-attention")
    demos_per_batch: int = Field(
        0, ge=0, description="0: a batch is random states; n: the states of n demo chunks, so each demo is encoded "
        "once for many states (layout cross)")
    imagined_share: float = Field(
        0.0, ge=0, le=1, description="share of robot demos that, each epoch, read an imagined skill list retold from "
        "the human training videos instead of their own (RHyME); 0: robot lists only (the paper's)")
    imagined_segments: int = Field(4, ge=1, description="parts a robot list is cut into for retelling")
    imagined_candidates: int = Field(
        1, ge=1, description="human videos each part can be retold from: each epoch a part reads the best window of "
        "one of the this many nearest videos, drawn uniformly; 1: always the nearest (RHyME's)")
    imagined_speeds: list[PositiveFloat] = Field(
        [1.0], min_length=1, description="playback speeds of the human training videos that imagined lists are "
        "retold from (faster: fewer z, each spanning more motion, as a faster prompt gives them); each epoch a "
        "retold list reads one speed drawn uniformly")
    list_speeds: tuple[PositiveFloat, PositiveFloat] = Field(
        (1.0, 1.0), description="each epoch, every skill list SAT reads is replayed at a speed drawn log-uniformly "
        "from this range (2: every other skill vector), as a faster or slower prompt shows it; (1, 1): as recorded")
    list_dropout: float = Field(0.0, ge=0, lt=1, description="each epoch, every skill vector of a list is left out "
                                "with this probability before the tokens are drawn")
    layers: int = Field(16, ge=1)
    heads: int = Field(4, ge=1)
    ff: int = Field(512, ge=8)
    epochs: int = Field(50, ge=1)
    batch: int = Field(64, ge=1)
    lr: float = Field(1e-4, gt=0)
    obs_range_floor: float = Field(0.2, gt=0, description="smallest range a low-dim obs dimension is normalised by")
    obs_noise: float = Field(0.01, ge=0, description="std of the training-time noise on low-dim observations")
    joint_noise: float = Field(
        0.0, ge=0, description="std of more training-time noise on the joint positions alone, on top of obs_noise: in "
        "closed loop the arm leaves the demonstrated path, so SAT should read the skill off the objects and the list "
        "rather than off where the arm is")
    history: int = Field(
        0, ge=0, description="control steps back of a second observation SAT reads beside the current one (from the "
        "episode's first step while it is younger): where the arm comes from tells a sub-task just done from one "
        "about to start; 0: the current observation alone (the paper's)")
    memory: list[PositiveInt] = Field(
        [], description="control steps back of past low-dim observations (the joints; with obs 'state' the object "
        "state too) SAT reads beside the current observation, each from the episode's first step while it is "
        "younger: where the arm has been tells a sub-task the camera cannot see done (the light switch) from one not "
        "yet begun; []: none (the paper's)")
    skill_memory: list[NonNegativeInt] = Field(
        [], description="control steps back at which SAT also reads the skill the robot itself executed: the z of "
        "its own latest clip that had ended by then (its camera through the skill encoder; zeros before one has): "
        "what it has done tells where in the prompt it is; obs 'image+proprio' only; []: none (the paper's)")
    holdout_fraction: float = Field(0.1, ge=0, lt=1)
    checkpoint_every: int = Field(200, ge=1)


class PolicyParams(Section):
    """Skill-conditioned diffusion policy."""

    obs: Literal["state", "image+proprio"] = "state"
    condition: Literal["z", "task", "none"] = Field(
        "z", description="z: discovered skills (XSkill); task: the current sub-task, one-hot (upper bound); none: no skill"
    )
    image_feature: int = Field(64, ge=1, description="the image network's output per image")
    image_encoder: ImageEncoder = "resnet18"
    image_shift: ImageShift = 0
    obs_range_floor: float = Field(0.2, gt=0, description="smallest range a low-dim obs dimension is normalised by")
    obs_noise: float = Field(0.01, ge=0, description="std of the training-time noise on low-dim observations")
    z_jitter: int = Field(0, ge=0, description="z policies, training only: each window reads the z of a step drawn "
                          "uniformly within this many steps of its own, in the same episode (a prompt's z is never "
                          "exactly in step with the rollout)")
    z_noise: float = Field(0.0, ge=0, description="z policies, training only: N(0, z_noise) on every entry of each "
                           "window's z, in z's units (SAT's z is never exactly a demonstration's)")
    obs_horizon: int = Field(2, ge=1)
    pred_horizon: int = Field(16, ge=1)
    action_horizon: int = Field(8, ge=1, description="actions executed per chunk (execution: chunks)")
    execution: Literal["chunks", "ensemble"] = Field(
        "chunks", description="chunks: execute action_horizon actions of a chunk, then replan; ensemble: a new chunk "
        "every step, the overlapping chunks' actions for this step averaged (temporal ensembling)")
    ensemble_decay: float = Field(0.2, ge=0, description="ensemble: a chunk's weight is exp(-decay x its age in steps)")
    network: Literal["unet", "mlp"] = Field(
        "unet", description="the denoiser: a 1-D FiLM U-Net (down_dims, kernel, groups) or an MLP (mlp_width, mlp_depth)")
    down_dims: tuple[int, ...] = (256, 512, 1024)
    kernel: int = Field(5, ge=1)
    groups: int = Field(8, ge=1)
    mlp_width: int = Field(512, ge=1)
    mlp_depth: int = Field(3, ge=1)
    mlp_film: bool = Field(False, description="mlp: the condition also scales and shifts every hidden layer (FiLM), "
                           "not only the first layer's input")
    relative_actions: bool = Field(
        False, description="actions as offsets from the latest observed qpos (same dims): holding still is 0"
    )
    prediction: Literal["epsilon", "sample"] = Field(
        "epsilon", description="what the denoiser predicts: the noise (Chi et al.) or the clean action chunk"
    )
    train_timesteps: int = Field(100, ge=1, description="DDPM steps in training")
    inference_steps: int = Field(10, ge=1, description="DDIM steps per action chunk")
    ema_power: float = 0.75
    lr: float = Field(1e-4, gt=0)
    weight_decay: float = 1e-6
    warmup_steps: int = Field(500, ge=0)
    batch: int = Field(128, ge=1)
    epochs: int = Field(100, ge=1)
    checkpoint_every: int = Field(500, ge=1)
    eval_every: int = Field(0, ge=0, description="optimizer steps between closed-loop checks (0: none)")
    eval_rollouts: int = Field(4, ge=1, description="rollouts per closed-loop check, spread over the validation orders")


class EvalParams(Section):
    rollouts: int = Field(50, ge=1, description="rollouts per prompt and condition")
    max_steps: int = Field(280, ge=1)
    obs_noise: float = Field(0.01, ge=0, description="std of the noise on observed joint and object positions")
    speeds: list[float] = Field([1.0, 1.5], description="playback speeds of the other embodiment's prompt")
    seed: int = Field(0, ge=0, description="rollout r uses seed + r (the paper: seeds 0-49)")
    record_frames: int = Field(1, ge=0, description="rollouts per condition rendered for the viewer (of the first test prompt)")
    batch: int = Field(25, ge=1, description="rollouts a worker runs side by side, their policy calls batched")
    tracked_cross_rollouts: int = Field(
        0, ge=0, description="rollouts per prompt of tracked_cross (0: not run), a diagnostic that needs paired videos: "
        "the human prompt's own z at the frame the robot tracker picks (splits 'the human z sit elsewhere' from 'SAT "
        "misreads them'); no viewer frames")
    tracked_state_rollouts: int = Field(
        0, ge=0, description="rollouts per prompt of tracked_state (0: not run; camera policies only), a diagnostic "
        "that reads the simulator state: the tracker matches the robot prompt on the joints and the objects' state "
        "instead of the joints alone (splits 'the joints do not tell the prompt's phase' from 'the policy does not "
        "follow z'); no viewer frames")


class Profile(Section):
    name: str = "unnamed"
    seed: int = 0
    engine: EngineParams = EngineParams()
    sim: SimParams = SimParams()
    collect: CollectParams = CollectParams()
    ingest: IngestParams = IngestParams()
    augment: AugmentParams = AugmentParams()
    skill: SkillParams = SkillParams()
    sat: SatParams = SatParams()
    policy: PolicyParams = PolicyParams()
    eval: EvalParams = EvalParams()

    @model_validator(mode="after")
    def _consistent(self) -> Profile:
        if self.augment.crop > self.augment.size:
            raise ValueError(f"augment.crop ({self.augment.crop}) must not exceed augment.size ({self.augment.size})")
        if self.augment.crop < 36:
            raise ValueError(f"augment.crop ({self.augment.crop}) is below 36, the skill encoder's smallest input")
        if self.policy.action_horizon > self.policy.pred_horizon:
            raise ValueError("policy.action_horizon must not exceed policy.pred_horizon")
        if self.sat.obs != self.policy.obs:
            raise ValueError(f"sat.obs ({self.sat.obs}) and policy.obs ({self.policy.obs}) differ: in rollouts both "
                             "read the same observation")
        if self.sat.image_encoder == "skill" and self.sat.image_feature != self.skill.width:
            raise ValueError(f"sat.image_encoder 'skill' reads skill-embed's frame CNN, whose features are skill.width "
                             f"({self.skill.width}) wide: sat.image_feature is {self.sat.image_feature}")
        if self.sat.skill_memory and self.sat.obs != "image+proprio":
            raise ValueError("sat.skill_memory reads the robot's own clips from its camera: it needs sat.obs "
                             f"'image+proprio' (got '{self.sat.obs}')")
        if self.sat.skill_memory and self.skill.clip_frames != "first_last":
            raise ValueError("sat.skill_memory embeds the robot's clips from the frames a rollout renders, the first "
                             "and the last: it needs skill.clip_frames 'first_last'")
        both = {tuple(o) for o in self.collect.validation_orders} & {tuple(o) for o in self.collect.held_out_orders}
        if both:
            raise ValueError(f"collect.validation_orders and collect.held_out_orders share {sorted(both)}: "
                             "an order tuned on cannot also be a test order")
        return self

    def get(self, dotted: str) -> Any:
        value: Any = self
        for part in dotted.split("."):
            value = getattr(value, part)
        return value


class ProfileError(ValueError):
    pass


def valid_keys(model: type[BaseModel] = Profile, prefix: str = "") -> list[str]:
    keys = []
    for name, field in model.model_fields.items():
        dotted = f"{prefix}{name}"
        keys.append(dotted)
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            keys += valid_keys(ann, dotted + ".")
    return keys


def _closest(key: str) -> str:
    match = difflib.get_close_matches(key, valid_keys(), n=1, cutoff=0.5)
    return f" (did you mean '{match[0]}'?)" if match else ""


def _format_errors(source: str, exc: ValidationError) -> str:
    lines = []
    for err in exc.errors():
        key = ".".join(str(p) for p in err["loc"])
        if not key:  # a rule across several keys
            lines.append(f"{source}: {err['msg'].removeprefix('Value error, ')}")
        elif err["type"] == "extra_forbidden":
            lines.append(f"{source}: unknown key '{key}'{_closest(key)}")
        else:
            lines.append(f"{source}: '{key}': {err['msg']} (got {err.get('input')!r})")
    return "\n".join(lines)


def _deep_merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def resolve_profile_path(name_or_path: str | Path) -> Path:
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise ProfileError(f"profile file not found: {path}")
        return path
    candidate = PROFILE_DIR / f"{name_or_path}.yaml"
    if not candidate.is_file():
        names = sorted(p.stem for p in PROFILE_DIR.glob("*.yaml"))
        raise ProfileError(f"unknown profile '{name_or_path}'; available: {', '.join(names)}")
    return candidate


def _read_raw(path: Path, seen: tuple[Path, ...] = ()) -> dict:
    if path.resolve() in seen:
        raise ProfileError(f"{path}: 'extends' forms a cycle")
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ProfileError(f"{path}: not valid YAML ({exc})") from exc
    if not isinstance(raw, dict):
        raise ProfileError(f"{path}: a profile must be a mapping of keys, got {type(raw).__name__}")
    parent = raw.pop("extends", None)
    if parent is not None:
        base = _read_raw(resolve_profile_path(parent), seen + (path.resolve(),))
        raw = _deep_merge(base, raw)
    return raw


def parse_override(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise ProfileError(f"--set '{text}': expected key=value")
    key, value = text.split("=", 1)
    return key.strip(), yaml.safe_load(value)


def apply_override(raw: dict, key: str, value: Any) -> dict:
    if key not in valid_keys():
        raise ProfileError(f"--set: unknown key '{key}'{_closest(key)}")
    out = _deep_merge(raw, {})
    node = out
    parts = key.split(".")
    for part in parts[:-1]:
        node[part] = dict(node.get(part) or {})
        node = node[part]
    node[parts[-1]] = value
    return out


def load_profile(name_or_path: str | Path = DEFAULT_PROFILE, overrides: list[str] = ()) -> Profile:
    path = resolve_profile_path(name_or_path)
    raw = _read_raw(path)
    raw.setdefault("name", path.stem)
    source = str(path)
    for text in overrides:
        key, value = parse_override(text)
        raw = apply_override(raw, key, value)
        source = f"{path} with --set"
    return validate(raw, source)


def validate(raw: dict, source: str) -> Profile:
    try:
        return Profile.model_validate(raw)
    except ValidationError as exc:
        raise ProfileError(_format_errors(source, exc)) from None
