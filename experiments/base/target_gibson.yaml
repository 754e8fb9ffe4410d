# Cross-domain target Gibson: `test` scores Gibson's val split; the row names the split file of
# its mode (data.test_split_file). fit never sees it: train and select on the source.
data:
  test_roots: ["${oc.env:COVIS_GIBSON_ROOT,data/covision/gvgg*}"]
  test_subset: val
