"""Inference backends for the denoiser: eager torch (always), ONNX Runtime and OpenVINO.

A small 1-D U-Net on a CPU spends most of its time in per-operator overhead, not in
arithmetic (about 0.04 GFLOP per forward at the default preset); a graph runtime runs the
exported network with far less overhead. A backend is a callable
``(A_k (B, Ta, Da), timestep (B,), global_cond (B, G)) -> (B, Ta, Da)`` handed to
:meth:`DiffusionPolicyModel.sample`; steps that need the exact gradient stay in torch.

A backend of a ``*-loop`` kind also exports the whole DDIM loop of one schedule as one graph
(:func:`_loop_onnx`: the timesteps and the alpha coefficients are constants, the initial noise
and the conditioning are inputs), so one runtime call does every denoising step; ``sample``
takes it when no member is guided during denoising (modes ``none`` and ``project``), and
the per-step path otherwise.
"""

from __future__ import annotations

import io
import sys
import threading
import warnings
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .diffusion import DiffusionPolicyModel, FusedLoop

# openvino-loop-bf16: openvino-loop at bf16 (a CPU with AVX-512 BF16 or AMX runs it natively);
# its plans differ from f32's by millimetres (tests/test_policy_backend.py bounds it), so it is
# chosen by name, never by auto.
BACKENDS = ("torch", "onnx", "onnx-loop", "openvino-loop", "openvino-loop-bf16")


class _DdimStep(nn.Module):
    """One unguided DDIM step (eta 0) from every block's FiLM output, for :func:`_loop_onnx`.

    Replicates diffusers' ``DDIMScheduler.step`` (the clean estimate clipped to ``±clip_range``
    when the scheduler clips, epsilon from the unclipped prediction) and the clean estimate
    :meth:`DiffusionPolicyModel.clean_estimate` records in the history.
    ``forward(a_k (B, Ta, Da), coef (4,), *films)`` -> ``A_{k-1}``, ``A_0|k``, with
    ``coef = (sqrt(abar_k), sqrt(1 - abar_k), sqrt(abar_prev), sqrt(1 - abar_prev))``.
    """

    def __init__(self, model: DiffusionPolicyModel) -> None:
        super().__init__()
        self.unet = model.unet
        self.epsilon = model.config.prediction_type == "epsilon"
        self.clip = model.action_normalizer.clip_range if model.config.clip_sample else None

    def forward(self, a_k: torch.Tensor, coef: torch.Tensor, *films: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sa, sb, sa_prev, sb_prev = coef[0], coef[1], coef[2], coef[3]
        # 1. predict
        out = self.unet.forward_film(a_k, list(films))
        # 2. the clean estimate (clipped as the scheduler clips) and epsilon
        if self.epsilon:
            x0, eps = (a_k - sb * out) / sa, out
        else:
            x0, eps = out, (a_k - sa * out) / sb
        if self.clip is not None:
            x0 = x0.clamp(-self.clip, self.clip)
        # 3. step
        return sa_prev * x0 + sb_prev * eps, x0


class _CondFilm(nn.Module):
    """The conditioning's part of every block's FiLM output: ``W_g mish(g)`` (no bias)."""

    def __init__(self, model: DiffusionPolicyModel) -> None:
        super().__init__()
        self.e = model.config.step_embed_dim
        self.linears = nn.ModuleList(block.film[1] for block in model.unet.film_blocks())

    def forward(self, global_cond: torch.Tensor) -> tuple[torch.Tensor, ...]:
        g = F.mish(global_cond)
        return tuple(F.linear(g, linear.weight[:, self.e:]) for linear in self.linears)


def _step_films(model: DiffusionPolicyModel, timesteps: list[int]) -> list[np.ndarray]:
    """Per block, the step's part of its FiLM output with the bias, ``(K, 2 C)``: FiLM takes
    ``W [mish(e_k) ; mish(g)] + b`` and Mish is elementwise, so the two parts add."""
    e = model.config.step_embed_dim
    with torch.no_grad():
        embeds = F.mish(model.unet.step_encoder(torch.tensor(timesteps)))  # (K, E)
        return [F.linear(embeds, block.film[1].weight[:, :e], block.film[1].bias).numpy()
                for block in model.unet.film_blocks()]


def ddim_coefficients(model: DiffusionPolicyModel, steps: int) -> tuple[list[int], np.ndarray]:
    """The DDIM-``steps`` timesteps and per step ``(sqrt(abar_k), sqrt(1 - abar_k), sqrt(abar_prev),
    sqrt(1 - abar_prev))`` ``(K, 4)``, in the scheduler's own float32 arithmetic."""
    scheduler = model.scheduler("ddim", steps)
    ratio = model.config.num_train_timesteps // steps
    timesteps = [int(t) for t in scheduler.timesteps]
    rows = []
    for t in timesteps:
        a = scheduler.alphas_cumprod[t]
        p = scheduler.alphas_cumprod[t - ratio] if t - ratio >= 0 else scheduler.final_alpha_cumprod
        rows.append(torch.stack([a ** 0.5, (1 - a) ** 0.5, p ** 0.5, (1 - p) ** 0.5]).float())
    return timesteps, torch.stack(rows).numpy()


_EXPORT_LOCK = threading.Lock()


def _export(module: nn.Module, args: tuple[torch.Tensor, ...], inputs: list[str], outputs: list[str],
            batched: dict[str, int]) -> bytes:
    """``module`` as ONNX bytes, with the batch axis of each name in ``batched`` dynamic."""
    buffer = io.BytesIO()
    # torch's exporter keeps global state: two threads exporting at once (the studio's warm-up
    # and its first inference) fail with "GLOBALS.in_onnx_export must be False".
    with _EXPORT_LOCK, warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        torch.onnx.export(module.eval(), args, buffer, input_names=inputs, output_names=outputs,
                          dynamic_axes={name: {axis: "B"} for name, axis in batched.items()},
                          opset_version=17, dynamo=False)
    return buffer.getvalue()


def _unet_onnx(model: DiffusionPolicyModel) -> bytes:
    cfg = model.config
    args = (torch.zeros(1, cfg.horizon, cfg.action_dim), torch.zeros(1, dtype=torch.long),
            torch.zeros(1, cfg.global_cond_dim))
    return _export(model.unet, args, ["sample", "timestep", "global_cond"], ["out"],
                   {"sample": 0, "timestep": 0, "global_cond": 0, "out": 0})


def _loop_onnx(model: DiffusionPolicyModel, steps: int) -> bytes:
    """The whole unguided DDIM-``steps`` loop as one ONNX graph.

    ``(a_T (B, Ta, Da), global_cond (B, G))`` -> ``a_0 (B, Ta, Da)``, ``a_k (K, B, Ta, Da)`` (the
    trajectory entering each step) and ``a0 (K, B, Ta, Da)`` (the clean estimate at each step),
    normalised. Built by chaining K copies of one exported step (:class:`_DdimStep`, its weights
    shared) after one exported :class:`_CondFilm`, with the schedule and each step's FiLM part
    as constants: exporting the unrolled loop through the tracer took 16.7 s here, this 2.1 s
    (a loaded 2-core machine).
    """
    import onnx
    from onnx import helper, numpy_helper

    cfg = model.config
    b = 1
    blocks = model.unet.film_blocks()
    widths = [2 * block.c_out for block in blocks]
    film_names = [f"film{j}" for j in range(len(blocks))]
    step = onnx.load_from_string(_export(
        _DdimStep(model), (torch.zeros(b, cfg.horizon, cfg.action_dim), torch.ones(4),
                           *(torch.zeros(b, w) for w in widths)),
        ["a_k", "coef", *film_names], ["a_next", "x0"],
        {"a_k": 0, **{name: 0 for name in film_names}, "a_next": 0, "x0": 0}))
    cond = onnx.load_from_string(_export(
        _CondFilm(model), (torch.zeros(b, cfg.global_cond_dim),), ["global_cond"],
        [f"cond_{name}" for name in film_names], {"global_cond": 0, **{f"cond_{n}": 0 for n in film_names}}))
    timesteps, coef = ddim_coefficients(model, steps)
    step_films = _step_films(model, timesteps)

    nodes, inits = [], []

    def add(graph: onnx.GraphProto, prefix: str, rename: dict[str, str], weights: str) -> None:
        """``graph``'s nodes with every internal value prefixed, the named values renamed and its
        initializers (weights) named under ``weights``."""
        local = {i.name for i in graph.initializer}
        name = lambda v: v if not v else weights + v if v in local else rename.get(v, prefix + v)  # noqa: E731
        for node in graph.node:
            copy = onnx.NodeProto()
            copy.CopyFrom(node)
            copy.name = prefix + node.name
            copy.input[:] = [name(v) for v in node.input]
            copy.output[:] = [name(v) for v in node.output]
            nodes.append(copy)

    def weights(graph: onnx.GraphProto, prefix: str) -> None:
        for init in graph.initializer:
            copy = onnx.TensorProto()
            copy.CopyFrom(init)
            copy.name = prefix + init.name
            inits.append(copy)

    weights(cond.graph, "c/")
    add(cond.graph, "c/", {"global_cond": "global_cond", **{f"cond_{n}": f"cond_{n}" for n in film_names}}, "c/")
    weights(step.graph, "u/")  # the U-Net's weights, once for every step
    a = "a_T"
    for k in range(len(timesteps)):
        inits.append(numpy_helper.from_array(coef[k], f"coef{k}"))
        for j, name in enumerate(film_names):
            inits.append(numpy_helper.from_array(step_films[j][k:k + 1], f"step_{name}_{k}"))
            nodes.append(helper.make_node("Add", [f"step_{name}_{k}", f"cond_{name}"], [f"{name}_{k}"]))
        add(step.graph, f"s{k}/", {"a_k": a, "coef": f"coef{k}", **{n: f"{n}_{k}" for n in film_names},
                                     "a_next": f"a{k + 1}", "x0": f"x0_{k}"}, "u/")
        a = f"a{k + 1}"
    inits.append(numpy_helper.from_array(np.array([0], np.int64), "axis0"))
    stack = lambda names, out: (  # noqa: E731
        [helper.make_node("Unsqueeze", [n, "axis0"], [n + "/u"]) for n in names]
        + [helper.make_node("Concat", [n + "/u" for n in names], [out], axis=0)])
    nodes += stack(["a_T"] + [f"a{k}" for k in range(1, len(timesteps))], "a_k")
    nodes += stack([f"x0_{k}" for k in range(len(timesteps))], "a0")
    nodes.append(helper.make_node("Identity", [a], ["a_0"]))
    f32 = onnx.TensorProto.FLOAT
    ta = [cfg.horizon, cfg.action_dim]
    graph = helper.make_graph(
        nodes, "ddim_loop",
        [helper.make_tensor_value_info("a_T", f32, ["B", *ta]),
         helper.make_tensor_value_info("global_cond", f32, ["B", cfg.global_cond_dim])],
        [helper.make_tensor_value_info("a_0", f32, ["B", *ta]),
         helper.make_tensor_value_info("a_k", f32, [len(timesteps), "B", *ta]),
         helper.make_tensor_value_info("a0", f32, [len(timesteps), "B", *ta])],
        inits)
    return helper.make_model(graph, opset_imports=step.opset_import, ir_version=step.ir_version).SerializeToString()


def _f32(x: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(x.detach().numpy(), dtype=np.float32)


class OnnxDenoiser:
    """The model's U-Net exported to ONNX and run by ONNX Runtime on the CPU.

    ``spinning``: whether ONNX Runtime's intra-op threads busy-wait for work after each run
    (its default) instead of sleeping. Measured on 2 cores (docs/results.md, latency): on is
    about 25% faster with the end-effector cost and the cheap gradient; off is faster, up to
    2x, where more torch work runs between two denoiser calls (the carried cost, the exact
    gradient), because the spinning threads hold the cores torch's threads need.
    ``loop``: also run an unguided DDIM loop as one graph (:meth:`fused_loop`).
    """

    def __init__(self, model: DiffusionPolicyModel, *, threads: int | None = None, spinning: bool = True,
                 loop: bool = False) -> None:
        import onnxruntime as ort

        self._model = model
        self._loop = loop
        self._loops: dict[int, Callable] = {}
        self._loops_lock = threading.Lock()
        self.options = ort.SessionOptions()
        self.options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        if threads is not None:
            self.options.intra_op_num_threads = threads
            self.options.inter_op_num_threads = 1
        self.options.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
        self.session = self._session(_unet_onnx(model))

    @property
    def spinning(self) -> bool:
        """Whether the session's intra-op threads busy-wait between runs."""
        return self.options.get_session_config_entry("session.intra_op.allow_spinning") == "1"

    def _session(self, graph: bytes):
        import onnxruntime as ort

        return ort.InferenceSession(graph, self.options, providers=["CPUExecutionProvider"])

    def __call__(self, sample: torch.Tensor, timestep: torch.Tensor, global_cond: torch.Tensor) -> torch.Tensor:
        """Same contract as ``ConditionalUnet1D.forward``."""
        out = self.session.run(["out"], {"sample": _f32(sample), "global_cond": _f32(global_cond),
                                         "timestep": np.ascontiguousarray(timestep.numpy(), dtype=np.int64)})[0]
        return torch.from_numpy(out)

    def fused_loop(self, scheduler: str, steps: int) -> FusedLoop | None:
        """The whole unguided loop of ``scheduler``-``steps`` as one call (see :data:`FusedLoop`),
        or None where this backend has none (no ``loop``, or a scheduler other than DDIM)."""
        if not self._loop or scheduler != "ddim":
            return None
        with self._loops_lock:  # a second caller waits for the first one's build
            return self._fused(steps)

    def _fused(self, steps: int) -> FusedLoop:
        if steps not in self._loops:
            session = self._session(_loop_onnx(self._model, steps))

            def run(a_t: torch.Tensor, cond: torch.Tensor) -> tuple[torch.Tensor, ...]:
                outs = session.run(["a_0", "a_k", "a0"], {"a_T": _f32(a_t), "global_cond": _f32(cond)})
                return tuple(torch.from_numpy(o) for o in outs)

            self._loops[steps] = run
        return self._loops[steps]


class OpenVinoDenoiser:
    """The same exported graphs compiled by OpenVINO for the CPU, per step and as one loop.

    ``precision``: OpenVINO's inference precision, ``f32`` (the default here: on a CPU with AMX
    OpenVINO's own default is ``bf16``) or ``bf16``."""

    def __init__(self, model: DiffusionPolicyModel, *, threads: int | None = None, precision: str = "f32") -> None:
        try:
            import openvino as ov
        except ImportError as exc:
            raise ImportError("the openvino backend needs the openvino package (`pip install openvino`, part of "
                              "`make setup`); the onnx and torch backends run without it") from exc
        if precision not in ("f32", "bf16"):
            raise ValueError(f"precision must be f32 or bf16, got {precision!r}")
        self._model = model
        self._core = ov.Core()
        self._config = {"INFERENCE_PRECISION_HINT": precision, "PERFORMANCE_HINT": "LATENCY"}
        if threads is not None:
            self._config["INFERENCE_NUM_THREADS"] = threads
        self._loops: dict[int, Callable] = {}
        self._loops_lock = threading.Lock()
        self._unet = self._compile(_unet_onnx(model))

    def _compile(self, graph: bytes):
        return self._core.compile_model(self._core.read_model(graph), "CPU", self._config).create_infer_request()

    def __call__(self, sample: torch.Tensor, timestep: torch.Tensor, global_cond: torch.Tensor) -> torch.Tensor:
        """Same contract as ``ConditionalUnet1D.forward``."""
        out = self._unet.infer({"sample": _f32(sample), "global_cond": _f32(global_cond),
                                "timestep": np.ascontiguousarray(timestep.numpy(), dtype=np.int64)})
        return torch.from_numpy(np.array(out["out"]))

    def fused_loop(self, scheduler: str, steps: int) -> FusedLoop | None:
        """As :meth:`OnnxDenoiser.fused_loop`."""
        if scheduler != "ddim":
            return None
        with self._loops_lock:
            return self._fused(steps)

    def _fused(self, steps: int) -> FusedLoop:
        if steps not in self._loops:
            request = self._compile(_loop_onnx(self._model, steps))

            def run(a_t: torch.Tensor, cond: torch.Tensor) -> tuple[torch.Tensor, ...]:
                outs = request.infer({"a_T": _f32(a_t), "global_cond": _f32(cond)})
                return tuple(torch.from_numpy(np.array(outs[name])) for name in ("a_0", "a_k", "a0"))

            self._loops[steps] = run
        return self._loops[steps]


def make_denoiser(model: DiffusionPolicyModel, backend: str, *, threads: int | None = None,
                  spinning: bool = True, precision: str = "f32") -> OnnxDenoiser | OpenVinoDenoiser | None:
    """The denoiser for ``backend`` (None means the model's own torch U-Net; ``spinning``: see
    :class:`OnnxDenoiser`; ``precision``: see :class:`OpenVinoDenoiser`)."""
    if backend == "torch":
        return None
    if backend in ("onnx", "onnx-loop"):
        return OnnxDenoiser(model, threads=threads, spinning=spinning, loop=backend == "onnx-loop")
    if backend == "openvino-loop":
        return OpenVinoDenoiser(model, threads=threads, precision=precision)
    if backend == "openvino-loop-bf16":
        return OpenVinoDenoiser(model, threads=threads, precision="bf16")
    raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")


# The f32 backends the studio's ``auto`` chooses between (their samples agree within 1e-4): both
# with the one-call loop, which the studio's default batch (project beside unguided) takes.
FASTEST_CANDIDATES = ("onnx-loop", "openvino-loop")


def fastest_backend(model: DiffusionPolicyModel, *, batch: int, threads: int | None = None, repeats: int = 20,
                    candidates: tuple[str, ...] = FASTEST_CANDIDATES) -> tuple[str, dict[str, float]]:
    """The candidate whose U-Net forward at ``batch`` is fastest on this machine, and every
    candidate's median ms; a candidate that does not build or run here (not installed, or its
    runtime fails on this machine) is left out.

    A DDIM inference is the forward run once per denoising step, so the forward orders the
    backends as the inference does; it takes a second or two, where compiling OpenVINO's
    one-call loop would take about ten. Falls back to ``torch`` when no candidate builds."""
    import time

    cfg = model.config
    gen = torch.Generator().manual_seed(0)
    sample = torch.randn((batch, cfg.horizon, cfg.action_dim), generator=gen)
    cond = torch.randn((batch, cfg.global_cond_dim), generator=gen)
    timestep = torch.full((batch,), cfg.num_train_timesteps // 2, dtype=torch.long)
    timings: dict[str, float] = {}
    for name in candidates:
        try:
            denoiser = make_denoiser(model, name, threads=threads, spinning=False)
            for _ in range(3):
                denoiser(sample, timestep, cond)
            seconds = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                denoiser(sample, timestep, cond)
                seconds.append(time.perf_counter() - t0)
        except Exception as exc:  # noqa: BLE001 - any failure leaves the candidate out, never the studio
            print(f"backend {name} left out of auto: {type(exc).__name__}: {exc}", file=sys.stderr)
            continue
        timings[name] = round(1000 * float(np.median(seconds)), 3)
    if not timings:
        return "torch", timings
    return min(timings, key=timings.get), timings
