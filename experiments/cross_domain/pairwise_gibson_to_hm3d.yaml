# Cross-domain transfer, pairwise: train on gibson, validate/test on hm3d. Paper IoU* / AUC 0.81 / 0.75.
extends: [../pairwise_gibson.yaml]
data:
  val_roots: ["${oc.env:COVIS_HM3D_ROOT,data/covision/hvgg/part*}"]
  test_roots: ["${oc.env:COVIS_HM3D_ROOT,data/covision/hvgg/part*}"]
