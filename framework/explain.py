"""Why did the model say so: Grad-CAM over a frame encoder and the attention over the frame sequence
(thesis Figs. 6.10-6.16), for a trained pipeline and any episodes. What Grad-CAM needs from the
encoder (its frames, pixels, network and layer) comes from its optional ``gradcam`` method.

Grad-CAM (the ``grad-cam`` package) needs a gradient from the predicted class back to the CNN's
last convolution block. For one chosen frame, a wrapper module runs the CNN on that frame and puts
its features into the episode's (otherwise fixed) feature sequence before the rest of the trained
model; so the map shows where in *that* frame the evidence for the episode's class lies. This works
for a frozen CNN (its features come from the cache otherwise) and for one trained with the model.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from .contract import GradCam, optional
from .errors import FwError


def _cam_stream(pipe: Any) -> tuple[str, GradCam]:
    """(stream name, what Grad-CAM needs) of the first stream whose chain holds an encoder that gives ``gradcam``:
    the last fit encoder of its chain, or the first trainable encoder of a chain without fit encoders."""
    for name, plan in pipe.plan.streams.items():
        fit = pipe.fit_encoders[name]
        cams = [optional(e, "gradcam")(None) for e in fit]
        if cams and cams[-1] is not None:
            return name, cams[-1]
        if any(c is not None for c in cams):
            raise FwError(
                f"stream '{name}': Grad-CAM needs the frame encoder to be the last fixed encoder of its chain"
            )
        if plan.neural and not fit:
            from .model import members

            make = optional(plan.neural[0].make(), "gradcam")
            cams = [make(m.chains[name][0]) for m in members(pipe.model)]
            if cams[0] is not None:  # an ensemble's CNNs: Grad-CAM averages the maps of every member's layer
                return name, cams[0] if len(cams) == 1 else dataclasses.replace(cams[0], layer=[c.layer for c in cams])
    raise FwError(
        "no stream of this model has an encoder that supports Grad-CAM (a frame CNN such as resnet18): "
        "Grad-CAM has nothing to look at"
    )


def _single_inputs(pipe: Any, episode: Any) -> dict[str, Any]:
    from .batches import EpisodeData, collate

    feats = pipe.features([episode])
    data = EpisodeData(feats, [0])
    return collate([data[0]])["inputs"]


class OneFrame(nn.Module):
    """Image -> class logits of the whole trained model, with every other frame's features held fixed."""

    def __init__(self, model: nn.Module, inputs: dict[str, Any], stream: str, index: int, encode: Any):
        super().__init__()
        self.model, self.inputs, self.stream, self.index, self.encode = model, inputs, stream, index, encode

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        row = self.encode(image)  # 1 x D
        x, mask = self.inputs[self.stream]
        x = torch.cat([x[:, : self.index], row[:, None].to(x.dtype), x[:, self.index + 1 :]], dim=1)
        logits = self.model({**self.inputs, self.stream: (x, mask)})
        return logits.mean(dim=1) if logits.ndim == 3 else logits  # a per-step head: the mean over the steps


def _attention(pipe: Any, stream: str) -> np.ndarray | None:
    """The attention over the frames of the last episode the model read (an ensemble's: its members' mean)."""
    from .model import members

    found = []
    for model in members(pipe.model):
        for module in model.chains[stream].modules():
            weights = getattr(module, "last_attention", None)
            if weights is not None:
                found.append(weights[0].cpu().numpy())
                break
    return np.mean(found, axis=0) if found else None


def explain_episodes(pipe: Any, episodes: list[Any], folder: Path, frames: int = 4) -> list[Path]:
    """Grad-CAM overlays (``gradcam_<episode>.png``) and, where the model has attention, the attention over
    the frames (``attention_<episode>.png``) of every episode. Returns the written files."""
    from pytorch_grad_cam import GradCAM
    from pytorch_grad_cam.utils.image import show_cam_on_image
    from pytorch_grad_cam.utils.model_targets import ClassifierOutputTarget

    from .report import _plt

    if pipe.model is None:
        raise FwError("Grad-CAM needs a neural model; this pipeline's head is fitted without gradients")
    stream, cam_spec = _cam_stream(pipe)
    modality = pipe.plan.streams[stream].modality
    folder.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    pipe.model.eval()
    # a fixed encoder's network makes the frame's feature row; a trained one runs inside the model on the pixels
    encode = cam_spec.network if cam_spec.network is not None else (lambda img: img.reshape(1, -1))
    for episode in episodes:
        inputs = _single_inputs(pipe, episode)
        with torch.no_grad():
            probs = torch.softmax(pipe.model(inputs), dim=-1)
            if probs.ndim == 3:
                probs = probs.mean(dim=1)
        pred = int(probs[0].argmax())
        attention = _attention(pipe, stream)
        raw_frames, times = cam_spec.frames(episode.streams[modality])
        n = len(raw_frames)
        if n == 0:
            continue
        picks = list(np.unique(np.linspace(0, n - 1, min(frames, n)).round().astype(int)))
        if attention is not None and len(attention) == n:
            top = int(np.argmax(attention))
            if top not in picks:
                picks[-1 if len(picks) > 1 else 0] = top
                picks = sorted(set(picks))
        pixels = cam_spec.pixels([raw_frames[i] for i in picks])
        overlays = []
        for k, index in enumerate(picks):
            wrapper = OneFrame(pipe.model, inputs, stream, index, encode)
            image = torch.from_numpy(pixels[k : k + 1]).requires_grad_(True)
            layers = cam_spec.layer if isinstance(cam_spec.layer, list) else [cam_spec.layer]
            with GradCAM(model=wrapper, target_layers=layers) as cam:
                heat = cam(input_tensor=image, targets=[ClassifierOutputTarget(pred)])[0]
            rgb = cam_spec.to_rgb(pixels[k])
            overlays.append((index, rgb, show_cam_on_image(rgb, heat, use_rgb=True), heat))
        plt = _plt()
        fig, axes = plt.subplots(2, len(overlays), figsize=(2.6 * len(overlays), 5.6), squeeze=False)
        for col, (index, rgb, overlay, _) in enumerate(overlays):
            axes[0, col].imshow(rgb)
            att = f", attention {attention[index]:.2f}" if attention is not None and len(attention) == n else ""
            axes[0, col].set_title(f"t = {times[index]:.1f} s{att}", fontsize=8)
            axes[1, col].imshow(overlay)
            for ax in axes[:, col]:
                ax.axis("off")
        true = f"true {episode.label}, " if episode.label in pipe.index else ""
        fig.suptitle(
            f"Grad-CAM of episode {episode.id} ({true}predicted {pipe.classes[pred]}, p = {float(probs[0, pred]):.2f})",
            fontsize=10,
        )
        fig.tight_layout()
        path = folder / f"gradcam_{_safe(episode.id)}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
        np.savez(
            folder / f"gradcam_{_safe(episode.id)}.npz",
            frames=np.array(picks),
            heatmaps=np.stack([h for *_, h in overlays]),
        )
        if attention is not None and len(attention) == n:
            fig, ax = plt.subplots(figsize=(7, 3))
            ax.bar(times, attention, width=0.8 * (np.median(np.diff(times)) if n > 1 else 0.1), color="#4c72b0")
            if episode.onset is not None:
                ax.axvline(episode.onset, color="crimson", ls="--", label="anomaly onset")
                ax.legend(fontsize=8)
            ax.set_xlabel("time (s)")
            ax.set_ylabel("attention received")
            ax.set_title(f"attention over the frames of {episode.id} (predicted {pipe.classes[pred]})", fontsize=10)
            fig.tight_layout()
            path = folder / f"attention_{_safe(episode.id)}.png"
            fig.savefig(path, dpi=100)
            plt.close(fig)
            written.append(path)
    return written


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
