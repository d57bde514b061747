# The improved design at YOLOv5n size (edge model)
# Chen et al. 2024 (cited in full in models/README.md), section 2.1 and Table 3; layer by layer it is YOLOv5 v6.x
# YOLOv5n with the changes listed below. Modules CoordAtt and BiFPNConcat: models/teabud_modules.py
# (call teabud_modules.register() before building). python models/table3.py checks the numbers.
# - CAM: coordinate attention at the start of the neck, on the 1x1 Conv after SPPF (layer 11)
# - BiFPN: the bottom-up P4 node also takes backbone P4 (layer 6), weighted fusion (red dotted arrow of Fig. 4)
# - GhostConv: every backbone Conv after the stem is a GhostConv, every backbone C3 a C3Ghost
nc: 2  # ST and AT in the paper; the trainer overrides it from data.yaml
depth_multiple: 0.33
width_multiple: 0.25
anchors:
  - [10,13, 16,30, 33,23]  # P3/8
  - [30,61, 62,45, 59,119]  # P4/16
  - [116,90, 156,198, 373,326]  # P5/32

backbone:
  # [from, number, module, args]
  [[-1, 1, Conv, [64, 6, 2, 2]],  # 0-P1/2
   [-1, 1, GhostConv, [128, 3, 2]],  # 1-P2/4
   [-1, 3, C3Ghost, [128]],
   [-1, 1, GhostConv, [256, 3, 2]],  # 3-P3/8
   [-1, 6, C3Ghost, [256]],
   [-1, 1, GhostConv, [512, 3, 2]],  # 5-P4/16
   [-1, 9, C3Ghost, [512]],
   [-1, 1, GhostConv, [1024, 3, 2]],  # 7-P5/32
   [-1, 3, C3Ghost, [1024]],
   [-1, 1, SPPF, [1024, 5]],  # 9
  ]

head:
  [[-1, 1, Conv, [512, 1, 1]],  # 10
   [-1, 1, CoordAtt, [512]],  # 11 (CAM)
   [-1, 1, nn.Upsample, [None, 2, 'nearest']],
   [[-1, 6], 1, Concat, [1]],  # cat backbone P4
   [-1, 3, C3, [512, False]],  # 14

   [-1, 1, Conv, [256, 1, 1]],  # 15
   [-1, 1, nn.Upsample, [None, 2, 'nearest']],
   [[-1, 4], 1, Concat, [1]],  # cat backbone P3
   [-1, 3, C3, [256, False]],  # 18 (P3/8-small)

   [-1, 1, Conv, [256, 3, 2]],
   [[-1, 15, 6], 1, BiFPNConcat, [1]],  # cat head P4 + backbone P4 (BiFPN)
   [-1, 3, C3, [512, False]],  # 21 (P4/16-medium)

   [-1, 1, Conv, [512, 3, 2]],
   [[-1, 11], 1, Concat, [1]],  # cat head P5
   [-1, 3, C3, [1024, False]],  # 24 (P5/32-large)

   [[18, 21, 24], 1, Detect, [nc, anchors]],  # Detect(P3, P4, P5)
  ]
