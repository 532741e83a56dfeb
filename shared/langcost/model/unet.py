"""The two-stream language-cost network (the paper's Fig. 3).

Shapes: B batch, P = ModelConfig.px.
  image  (B, 3, P, P) float in [0, 1]
  state  (B, 1, P, P) the robot's position drawn as a blob
  text   (B, text_dim) frozen language embedding
  vision (B, image_dim) frozen image embedding (CLIP only; may be absent)

The U-Net stream encodes image + state (plus two coordinate channels, so
"left of" and "up" are easy to express); the embeddings are projected and
tiled over the bottleneck, concatenated with it, and decoded with skip
connections. With ``ModelConfig.film`` the projected embedding also scales
and shifts the features of every encoder and decoder block (FiLM): joined at
the bottleneck alone, the language reached the full-resolution path only
through a 4x4 map, and the networks learned the start blob but no paths.
``LanguageCostModel`` holds the cost network (2 output maps: position cost,
velocity map) and the mask network (1 map of logits).
"""

from __future__ import annotations

import torch
from torch import nn

from langcost.config.model import ModelConfig


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1),
        nn.BatchNorm2d(c_out),
        nn.SiLU(inplace=True),
        nn.Conv2d(c_out, c_out, 3, padding=1),
        nn.BatchNorm2d(c_out),
        nn.SiLU(inplace=True),
    )


class LanguageUNet(nn.Module):
    """One network of the pair: image + state + embeddings -> ``out_channels`` maps."""

    def __init__(self, cfg: ModelConfig, out_channels: int) -> None:
        super().__init__()
        self.cfg = cfg
        c = cfg.base_channels
        widths = [c * 2**i for i in range(cfg.depth + 1)]  # per level, bottleneck last
        self.use_encoder = cfg.ablation != "no-unet-encoder"
        self.downs = nn.ModuleList()
        c_prev = 6 if cfg.coords else 4
        for w in widths[:-1]:
            self.downs.append(_block(c_prev, w))
            c_prev = w
        self.pool = nn.MaxPool2d(2)
        self.bottleneck = _block(c_prev, widths[-1])
        emb_in = cfg.text_dim + cfg.image_dim
        self.embed = nn.Sequential(
            nn.Linear(emb_in, 2 * cfg.embed_channels), nn.SiLU(), nn.Linear(2 * cfg.embed_channels, cfg.embed_channels)
        )
        self.fuse = _block(widths[-1] + cfg.embed_channels, widths[-1])
        self.ups = nn.ModuleList()
        self.up_blocks = nn.ModuleList()
        c_prev = widths[-1]
        for w in reversed(widths[:-1]):
            self.ups.append(nn.ConvTranspose2d(c_prev, w, 2, stride=2))
            skip = w if self.use_encoder else 0
            self.up_blocks.append(_block(w + skip, w))
            c_prev = w
        self.head = nn.Conv2d(c_prev, out_channels, 1)
        film_widths = widths[:-1] + list(reversed(widths[:-1])) if cfg.film else []
        self.films = nn.ModuleList(nn.Linear(cfg.embed_channels, 2 * w) for w in film_widths)
        for f in self.films:  # start as the identity modulation
            nn.init.zeros_(f.weight)
            nn.init.zeros_(f.bias)

    def _film(self, i: int, x: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
        if not self.cfg.film:
            return x
        gamma, beta = self.films[i](e).chunk(2, dim=1)
        return x * (1 + gamma[:, :, None, None]) + beta[:, :, None, None]

    def forward(
        self, image: torch.Tensor, state: torch.Tensor, text: torch.Tensor, vision: torch.Tensor | None
    ) -> torch.Tensor:
        cfg = self.cfg
        b, _, p, _ = image.shape
        if cfg.ablation == "no-vision":
            image = torch.zeros_like(image)
            state = torch.zeros_like(state)
            vision = None
        if cfg.ablation == "no-language":
            text = torch.zeros_like(text)
        emb = (
            text
            if cfg.image_dim == 0
            else torch.cat([text, vision if vision is not None else text.new_zeros(b, cfg.image_dim)], 1)
        )
        e = self.embed(emb)
        side = p // 2**cfg.depth
        e_map = e[:, :, None, None].expand(-1, -1, side, side)
        skips = []
        n_down = len(self.downs)
        if self.use_encoder:
            x = torch.cat([image, state], 1)
            if cfg.coords:
                ys = torch.linspace(-1, 1, p, device=image.device)
                yy, xx = torch.meshgrid(ys, ys, indexing="ij")
                x = torch.cat([x, xx.expand(b, 1, p, p), -yy.expand(b, 1, p, p)], 1)
            for i, down in enumerate(self.downs):
                x = self._film(i, down(x), e)
                skips.append(x)
                x = self.pool(x)
            x = self.bottleneck(x)
        else:  # the decoder sees the embeddings alone (the paper's No-U-Net-Encoder)
            x = image.new_zeros(b, self.bottleneck[0].out_channels, side, side)
        x = self.fuse(torch.cat([x, e_map], 1))
        for j, (up, blk) in enumerate(zip(self.ups, self.up_blocks, strict=True)):
            x = up(x)
            if self.use_encoder:
                x = torch.cat([x, skips.pop()], 1)
            x = self._film(n_down + j, blk(x), e)
        return self.head(x)


class LanguageCostModel(nn.Module):
    """C and M as two networks, or as one with both heads (``ModelConfig.trunk``).

    ``forward`` returns raw outputs for training.

    Returns (cost (B, 2, P, P) in [0, 1] after a sigmoid: position and
    velocity maps; mask_logits (B, 1, P, P)).
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        if cfg.trunk == "shared":  # one U-Net, three maps: the mask reads the same features as the cost
            self.trunk = LanguageUNet(cfg, 3)
        else:
            self.cost_net = LanguageUNet(cfg, 2)
            self.mask_net = LanguageUNet(cfg, 1)
        # a fixed whitening of the frozen text embedding, fitted on the training texts (see fit_text_whitening)
        self.register_buffer("text_mean", torch.zeros(cfg.text_dim))
        self.register_buffer("text_whiten", torch.eye(cfg.text_dim))

    @torch.no_grad()
    def fit_text_whitening(self, embeddings: torch.Tensor, floor: float = 1e-3) -> None:
        """PCA-whiten the text embeddings (eigenvalues floored at ``floor``).

        Sentence embeddings of "go to the left of the bleach" and "... right of the bleach"
        have a cosine of 0.99: the object dominates and the spatial word is a small
        direction. Whitening over the training texts brings that to 0.83 (above / below
        0.98 -> 0.65) so the trainable layers see the relation words from the start.
        """
        e = embeddings.double()
        mean = e.mean(0)
        cov = torch.cov((e - mean).T)
        vals, vecs = torch.linalg.eigh(cov)
        w = vecs @ torch.diag(vals.clamp_min(floor).rsqrt()) @ vecs.T
        w = w / ((e - mean) @ w).norm(dim=1).mean()  # whitened training texts keep a mean norm of 1, as before
        self.text_mean.copy_(mean.float())
        self.text_whiten.copy_(w.float())

    def forward(
        self, image: torch.Tensor, state: torch.Tensor, text: torch.Tensor, vision: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        text = (text - self.text_mean) @ self.text_whiten
        if self.cfg.trunk == "shared":
            out = self.trunk(image, state, text, vision)
            return torch.sigmoid(out[:, :2]), out[:, 2:]
        cost = torch.sigmoid(self.cost_net(image, state, text, vision))
        mask_logits = self.mask_net(image, state, text, vision)
        return cost, mask_logits
