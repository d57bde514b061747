# Fine-tuning hyperparameters (`train.py fit --weights W --hyp models/hyp.finetune.yaml`):
# hyp.paper.yaml's augmentation with a learning rate for a trained model: lr0 0.002 decaying
# to 0.0004, no warm-up (its bias rate of 0.1 undid the trained detector's first epoch).
lr0: 0.002
lrf: 0.2
momentum: 0.937
weight_decay: 0.0005
warmup_epochs: 0.0
warmup_momentum: 0.8
warmup_bias_lr: 0.0
box: 0.05
cls: 0.5
cls_pw: 1.0
obj: 1.0
obj_pw: 1.0
iou_t: 0.20
anchor_t: 4.0
fl_gamma: 0.0
hsv_h: 0.015      # hue: small, as yolov5 (the paper names colour +-0.2: saturation below)
hsv_s: 0.2        # colour +-0.2
hsv_v: 0.2        # brightness +-0.2
degrees: 30.0     # rotation +-30 degrees
translate: 0.1    # translation 0.1 x width / height
scale: 0.2        # crop 0.8: scale gain in [0.8, 1.2]
shear: 0.0
perspective: 0.0
flipud: 0.0
fliplr: 0.5       # mirroring, 50 %
mosaic: 1.0       # mosaic of four images
mixup: 0.0
copy_paste: 0.0
