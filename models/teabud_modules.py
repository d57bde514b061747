"""The two modules the improved YOLOv5 of Chen et al. (2024) needs and the yolov5 package lacks.

* ``CoordAtt``: coordinate attention (Hou, Zhou and Feng, CVPR 2021), in the layout of the
  authors' reference implementation (pooling along H and along W, a shared 1x1 conv + BN +
  h-swish on the concatenated (H+W) x 1 map, then one 1x1 conv + sigmoid per direction).
  Channels in = channels out; the hidden width is ``max(8, c // reduction)``.
* ``BiFPNConcat``: the BiFPN "fast normalised fusion" (Tan et al., EfficientDet 2020) of two or
  three same-sized maps, concatenated along channels: each input is scaled by a learnt
  non-negative weight, the weights normalised to sum to one. With three inputs it is the extra
  connection of the paper's Figure 4 (backbone P4 joined to the bottom-up P4 node).

``register()`` makes both names known to the yolov5 model parser, so the model yamls in this
directory can use them. Channel arguments in those yamls are written as
``make_divisible(C * gw, 8)``: the parser evaluates argument strings in its own scope, where
``gw`` is the width multiple, so one yaml serves every model size.
"""

import torch
import torch.nn as nn


class HSigmoid(nn.Module):
    def __init__(self):
        super().__init__()
        self.relu = nn.ReLU6(inplace=True)

    def forward(self, x):
        return self.relu(x + 3) / 6


class HSwish(nn.Module):
    def __init__(self):
        super().__init__()
        self.sigmoid = HSigmoid()

    def forward(self, x):
        return x * self.sigmoid(x)


class CoordAtt(nn.Module):
    """Coordinate attention; ``CoordAtt(c, reduction=32)`` keeps the channel count ``c``."""

    def __init__(self, c, reduction=32):
        super().__init__()
        mip = max(8, c // reduction)
        self.pool_h = nn.AdaptiveAvgPool2d((None, 1))
        self.pool_w = nn.AdaptiveAvgPool2d((1, None))
        self.conv1 = nn.Conv2d(c, mip, 1)
        self.bn1 = nn.BatchNorm2d(mip)
        self.act = HSwish()
        self.conv_h = nn.Conv2d(mip, c, 1)
        self.conv_w = nn.Conv2d(mip, c, 1)

    def forward(self, x):
        h, w = x.shape[2], x.shape[3]
        x_h = self.pool_h(x)  # n c h 1
        x_w = self.pool_w(x).permute(0, 1, 3, 2)  # n c w 1
        y = self.act(self.bn1(self.conv1(torch.cat([x_h, x_w], dim=2))))
        x_h, x_w = torch.split(y, [h, w], dim=2)
        a_h = self.conv_h(x_h).sigmoid()
        a_w = self.conv_w(x_w.permute(0, 1, 3, 2)).sigmoid()
        return x * a_w * a_h


class BiFPNConcat(nn.Module):
    """Weighted concatenation of ``n`` maps (fast normalised fusion), along ``dimension``."""

    def __init__(self, n=2, dimension=1, eps=1e-4):
        super().__init__()
        self.d = dimension
        self.eps = eps
        self.w = nn.Parameter(torch.ones(n, dtype=torch.float32))

    def forward(self, x):
        w = torch.relu(self.w)
        w = w / (w.sum() + self.eps)
        return torch.cat([w[i] * t for i, t in enumerate(x)], self.d)


def register():
    """Teach ``yolov5.models.yolo.parse_model`` the two modules (idempotent).

    The parser only knows channel arithmetic for its own modules, so it is wrapped: a
    ``CoordAtt`` entry gets its channel argument scaled by the width multiple like a ``Conv``'s,
    and a ``BiFPNConcat`` entry is parsed as a ``Concat`` (whose output channels are the sum of
    its inputs') and then replaced by a ``BiFPNConcat`` over the same inputs. Every model built
    afterwards, by ``Model(yaml)`` or by the yolov5 trainer, goes through the wrapper."""
    import copy

    import yolov5.models.yolo as yolo
    from yolov5.utils.general import make_divisible

    if getattr(yolo.parse_model, "teabud", False):
        return
    parse = yolo.parse_model

    def parse_model(d, ch):
        d = copy.deepcopy(d)
        gw = d["width_multiple"]
        bifpn = []
        for i, layer in enumerate(d["backbone"] + d["head"]):
            if layer[2] == "CoordAtt":
                layer[3] = [make_divisible(layer[3][0] * gw, 8), *layer[3][1:]]
            elif layer[2] == "BiFPNConcat":
                layer[2] = "Concat"
                bifpn.append(i)
        layers, save = parse(d, ch)
        for i in bifpn:
            old = layers[i]
            new = BiFPNConcat(len(old.f), old.d)
            new.i, new.f, new.type, new.np = old.i, old.f, "BiFPNConcat", len(old.f)
            layers[i] = new
        return layers, save

    parse_model.teabud = True
    yolo.parse_model = parse_model
    yolo.CoordAtt = CoordAtt
