# Cross-domain transfer, pairwise: train on hm3d, validate/test on gibson. Paper IoU* / AUC 0.83 / 0.76.
extends: [../pairwise_hm3d.yaml]
data:
  val_roots: ["${oc.env:COVIS_GIBSON_ROOT,data/covision/gvgg*}"]
  test_roots: ["${oc.env:COVIS_GIBSON_ROOT,data/covision/gvgg*}"]
