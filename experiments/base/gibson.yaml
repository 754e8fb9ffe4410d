# Co-VisiON Gibson. The one line a user edits: export COVIS_GIBSON_ROOT=/data/covision/gvgg*
# (a root or glob of roots holding temp/More_vis/{Scene}-{v}/{floor}/saved_obs/).
data:
  train_roots: ["${oc.env:COVIS_GIBSON_ROOT,data/covision/gvgg*}"]
