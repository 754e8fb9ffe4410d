# Cross-domain transfer, multiview: train on gibson, validate/test on hm3d. Paper IoU* / AUC 0.72 / 0.71.
extends: [../multiview_gibson.yaml]
data:
  val_roots: ["${oc.env:COVIS_HM3D_ROOT,data/covision/hvgg/part*}"]
  test_roots: ["${oc.env:COVIS_HM3D_ROOT,data/covision/hvgg/part*}"]
