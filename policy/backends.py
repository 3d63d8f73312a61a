"""Inference backends for the denoiser: eager torch (always) and ONNX Runtime.

A small 1-D U-Net on a CPU spends most of its time in per-operator overhead, not in
arithmetic (about 0.04 GFLOP per forward at the default preset); ONNX Runtime runs the
exported graph with far less overhead. A backend is a callable
``(A_k (B, Ta, Da), timestep (B,), global_cond (B, G)) -> (B, Ta, Da)`` handed to
:meth:`DiffusionPolicyModel.sample`; steps that need the exact gradient stay in torch.
"""

from __future__ import annotations

import io
import warnings

import numpy as np
import torch

from .diffusion import DiffusionPolicyModel

BACKENDS = ("torch", "onnx")


class OnnxDenoiser:
    """The model's U-Net exported to ONNX and run by ONNX Runtime on the CPU.

    ``spinning``: whether ONNX Runtime's intra-op threads busy-wait for work after each run
    (its default) instead of sleeping. Measured on 2 cores (docs/results.md, latency): on is
    about 25% faster with the end-effector cost and the cheap gradient; off is faster, up to
    2x, where more torch work runs between two denoiser calls (the carried cost, the exact
    gradient), because the spinning threads hold the cores torch's threads need.
    """

    def __init__(self, model: DiffusionPolicyModel, *, threads: int | None = None, spinning: bool = True) -> None:
        import onnxruntime as ort

        cfg = model.config
        unet = model.unet.eval()
        args = (
            torch.zeros(1, cfg.horizon, cfg.action_dim),
            torch.zeros(1, dtype=torch.long),
            torch.zeros(1, cfg.global_cond_dim),
        )
        buffer = io.BytesIO()
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                unet, args, buffer, input_names=["sample", "timestep", "global_cond"], output_names=["out"],
                dynamic_axes={"sample": {0: "B"}, "timestep": {0: "B"}, "global_cond": {0: "B"}, "out": {0: "B"}},
                opset_version=17, dynamo=False,
            )
        options = ort.SessionOptions()
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        if threads is not None:
            options.intra_op_num_threads = threads
            options.inter_op_num_threads = 1
        options.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
        self.session = ort.InferenceSession(buffer.getvalue(), options, providers=["CPUExecutionProvider"])

    def __call__(self, sample: torch.Tensor, timestep: torch.Tensor, global_cond: torch.Tensor) -> torch.Tensor:
        """Same contract as ``ConditionalUnet1D.forward``."""
        out = self.session.run(
            ["out"],
            {
                "sample": np.ascontiguousarray(sample.detach().numpy(), dtype=np.float32),
                "timestep": np.ascontiguousarray(timestep.numpy(), dtype=np.int64),
                "global_cond": np.ascontiguousarray(global_cond.detach().numpy(), dtype=np.float32),
            },
        )[0]
        return torch.from_numpy(out)


def make_denoiser(model: DiffusionPolicyModel, backend: str, *, threads: int | None = None,
                  spinning: bool = True) -> OnnxDenoiser | None:
    """The denoiser for ``backend`` (None means the model's own torch U-Net; ``spinning``: see
    :class:`OnnxDenoiser`)."""
    if backend == "torch":
        return None
    if backend == "onnx":
        return OnnxDenoiser(model, threads=threads, spinning=spinning)
    raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
