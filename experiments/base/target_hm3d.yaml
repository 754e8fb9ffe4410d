# Cross-domain target HM3D: `test` scores HM3D's own val split (the seeded scene-disjoint 90/10
# split an in-domain HM3D run validates on). fit never sees it: train and select on the source.
data:
  test_roots: ["${oc.env:COVIS_HM3D_ROOT,data/covision/hvgg/part*}"]
  test_subset: val
