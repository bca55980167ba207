"""Several classifiers, trained from different seeds, run as one (imported with torch,
only when a weights file asks for `members` > 1)."""
from __future__ import annotations

import torch
from torch import nn


class MeanOfMembers(nn.Module):
    """The log of the members' mean softmax, so `softmax(out)` is their mean probability
    and every caller sees one classifier. Why: one classifier's frame accuracy on PDT's
    held-out validation files moved by up to 6 points from one epoch or seed to the next;
    the mean of five moved by 0.5 (docs/frcnn.md)."""

    def __init__(self, members):
        super().__init__()
        self.members = nn.ModuleList(members)

    def forward(self, x):
        p = torch.stack([torch.softmax(m(x), 1) for m in self.members]).mean(0)
        return torch.log(p.clamp_min(1e-12))
