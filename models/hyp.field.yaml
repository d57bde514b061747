# Training hyperparameters of the field model (real photos and randomized synthetic frames
# together, from models/yolov5n-cbg-field.onnx's weights, 640 px): yolov5's hyp.scratch-low.yaml
# with augmentation for few images and dense small objects. Scale 0.5-1.5 and mosaic put
# shoots of 5-60 px in every batch; copy-paste cuts shoots out along their polygons and pastes
# them mirrored where they overlap nothing (the synthetic frames' labels are boxes written as
# polygons); colour wider than yolov5's default, as a camera, a light and a season differ from
# the photos. Rotation +-15 degrees, not the paper's 30: a rotated synthetic box grows by
# up to a third, and the pose stage needs tight BL1 boxes.
lr0: 0.01
lrf: 0.01
momentum: 0.937
weight_decay: 0.0005
warmup_epochs: 3.0
warmup_momentum: 0.8
warmup_bias_lr: 0.1
box: 0.05
cls: 0.5
cls_pw: 1.0
obj: 1.0
obj_pw: 1.0
iou_t: 0.20
anchor_t: 4.0
fl_gamma: 0.0
hsv_h: 0.03
hsv_s: 0.6
hsv_v: 0.4
degrees: 15.0
translate: 0.1
scale: 0.5
shear: 0.0
perspective: 0.0
flipud: 0.0
fliplr: 0.5
mosaic: 1.0
mixup: 0.0
copy_paste: 0.3
