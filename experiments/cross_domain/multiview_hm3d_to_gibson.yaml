# Cross-domain transfer, multiview: train on hm3d, validate/test on gibson. Paper IoU* / AUC 0.72 / 0.72.
extends: [../multiview_hm3d.yaml]
data:
  val_roots: ["${oc.env:COVIS_GIBSON_ROOT,data/covision/gvgg*}"]
  test_roots: ["${oc.env:COVIS_GIBSON_ROOT,data/covision/gvgg*}"]
