"""all-MiniLM-L6-v2 run directly from its safetensors weights and its ``tokenizer.json``.

The sentence-transformers package computes the same embeddings, but importing it
pulls in transformers, scikit-learn and more, seconds before the first correction
can be answered, paid again by every restarted inference service. The model itself
is a 6-layer BERT encoder with mean pooling, small enough to state here over torch,
``tokenizers`` and ``safetensors``; a test checks it against sentence-transformers
on the same texts.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class BertShape:
    """The encoder's sizes, read from the checkpoint's ``config.json``."""

    layers: int
    hidden: int
    heads: int
    layer_norm_eps: float
    max_tokens: int

    @classmethod
    def from_dir(cls, model_dir: Path) -> BertShape:
        cfg = json.loads((model_dir / "config.json").read_text())
        if cfg.get("model_type") != "bert" or cfg.get("hidden_act") != "gelu":
            raise ValueError(f"{model_dir}: not a BERT encoder with GELU ({cfg.get('model_type')!r})")
        st_cfg = model_dir / "sentence_bert_config.json"
        max_tokens = json.loads(st_cfg.read_text()).get("max_seq_length", 256) if st_cfg.exists() else 256
        return cls(
            layers=int(cfg["num_hidden_layers"]),
            hidden=int(cfg["hidden_size"]),
            heads=int(cfg["num_attention_heads"]),
            layer_norm_eps=float(cfg["layer_norm_eps"]),
            max_tokens=min(int(max_tokens), int(cfg["max_position_embeddings"])),
        )


class MiniLM:
    """Tokenise, encode and mean-pool like sentence-transformers' all-MiniLM-L6-v2 pipeline."""

    def __init__(self, model_dir: str | Path, device: str = "cpu", batch_size: int = 64) -> None:
        from safetensors.torch import load_file
        from tokenizers import Tokenizer

        model_dir = Path(model_dir)
        self.shape = BertShape.from_dir(model_dir)
        self.batch_size = batch_size
        self.device = torch.device(device)
        weights = load_file(str(model_dir / "model.safetensors"))
        self._w = {k: v.to(self.device, torch.float32) for k, v in weights.items()}
        self._tok = Tokenizer.from_file(str(model_dir / "tokenizer.json"))
        self._tok.enable_truncation(self.shape.max_tokens)
        self._tok.enable_padding(pad_id=0, pad_token="[PAD]")

    def _layer_norm(self, x: torch.Tensor, name: str) -> torch.Tensor:
        w = self._w
        return F.layer_norm(x, (self.shape.hidden,), w[f"{name}.weight"], w[f"{name}.bias"], self.shape.layer_norm_eps)

    def _dense(self, x: torch.Tensor, name: str) -> torch.Tensor:
        return F.linear(x, self._w[f"{name}.weight"], self._w[f"{name}.bias"])

    def _forward(self, ids: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Token embeddings (B, T, hidden) of a padded batch; ``mask`` is 1 on real tokens."""
        w, s = self._w, self.shape
        b, t = ids.shape
        x = (
            w["embeddings.word_embeddings.weight"][ids]
            + w["embeddings.position_embeddings.weight"][:t]
            + w["embeddings.token_type_embeddings.weight"][0]
        )
        x = self._layer_norm(x, "embeddings.LayerNorm")
        keep = mask[:, None, None, :].bool()  # (B, 1, 1, T): every query may attend to real keys only
        head = s.hidden // s.heads
        for i in range(s.layers):
            p = f"encoder.layer.{i}"
            q, k, v = (
                self._dense(x, f"{p}.attention.self.{n}").view(b, t, s.heads, head).transpose(1, 2)
                for n in ("query", "key", "value")
            )
            a = F.scaled_dot_product_attention(q, k, v, attn_mask=keep).transpose(1, 2).reshape(b, t, s.hidden)
            x = self._layer_norm(x + self._dense(a, f"{p}.attention.output.dense"), f"{p}.attention.output.LayerNorm")
            h = F.gelu(self._dense(x, f"{p}.intermediate.dense"))
            x = self._layer_norm(x + self._dense(h, f"{p}.output.dense"), f"{p}.output.LayerNorm")
        return x

    def _batches(self, texts: list[str]):
        """(indices, ids, mask) per batch, texts of similar length together so padding stays small."""
        order = sorted(range(len(texts)), key=lambda i: len(texts[i]))
        for start in range(0, len(order), self.batch_size):
            idx = order[start : start + self.batch_size]
            enc = self._tok.encode_batch([texts[i] for i in idx])
            ids = torch.tensor([e.ids for e in enc], dtype=torch.long, device=self.device)
            mask = torch.tensor([e.attention_mask for e in enc], dtype=torch.float32, device=self.device)
            yield idx, ids, mask

    @torch.inference_mode()
    def encode(self, texts: list[str]) -> np.ndarray:
        """Unit-length sentence embeddings (N, hidden): the mean of the real tokens' embeddings."""
        out = np.zeros((len(texts), self.shape.hidden), np.float32)
        for idx, ids, mask in self._batches(list(texts)):
            tok = self._forward(ids, mask)
            pooled = (tok * mask[..., None]).sum(1) / mask.sum(1, keepdim=True).clamp_min(1e-9)
            out[idx] = F.normalize(pooled, dim=-1).cpu().numpy()
        return out

    @torch.inference_mode()
    def encode_tokens(self, texts: list[str]) -> list[np.ndarray]:
        """Per text, its contextual token embeddings (T, hidden), [CLS] and [SEP] included, padding not."""
        out: list[np.ndarray] = [np.zeros((0, self.shape.hidden), np.float32)] * len(texts)
        for idx, ids, mask in self._batches(list(texts)):
            tok = self._forward(ids, mask).cpu().numpy()
            lengths = mask.sum(1).long().tolist()
            for j, i in enumerate(idx):
                out[i] = np.ascontiguousarray(tok[j, : lengths[j]], np.float32)
        return out
