# A smaller map of the same route (issue 9; docs/hierarchy.md, phase 5). A teach overlay: give it
# after teach.yaml, e.g.
#   ros2 run ltmap_ros teach --ros-args --params-file <share>/config/teach.yaml \
#       --params-file <share>/config/teach_compact.yaml -p map_path:=route.ltmap
#   ltmap teach BAG --params <share>/config/teach_compact.yaml --out route.ltmap
# (the later file wins; what it does not set keeps its default). The repeat node needs nothing:
# the map file carries its tree options. Why these values: tracking landmarks through the teach
# frames gives each one descriptor (its identity), storing only those seen in 5 frames or more
# drops the unrepeatable ones (30 % fewer entries than 3), the two tree rules keep the tree wide
# (depth 5), and the map file (format 3) stores each distinct descriptor once (half the entries
# share theirs). No identity gate (tree_identity_max_angle_deg): with 5-frame tracks it gives no
# smaller map (709-895 kB per 100 m, seeds 0-19; the home runs it once failed were the navigator's,
# mended by nav_passed_own_entries and nav_recover_advances, phase 9; config/levels.yaml uses the
# gate for level pruning). On 100 m routes (seeds 0-9, 2.5 Hz bags; docs/hierarchy.md, phase
# 5): whole maps arrived 20/20 (10 forward, 10 home), 736-875 kB per 100 m against 1.37-1.76 MB
# with the identity-gate options of phase 3 (seed 0), depth 4-5, 82-87 % of a flat list.
# live: a running node applies a change at once; restart: it takes the change and rebuilds what
# uses it; read-only: fixed once the node runs.
teach:
  ros__parameters:
    # Track landmarks through every frame: largest bearing change of one landmark between
    # consecutive frames (a tracked landmark keeps the descriptor of its first sighting). 0: no
    # tracking [deg]. (float, [0.0, 180.0], read-only)
    track_max_angle_deg: 8.0
    # Store only landmarks tracked through at least this many frames (needs track_max_angle_deg >
    # 0; frames are decided that many frames late). 1: all. (int, [1, 1000], read-only)
    min_track_frames: 5
    # Tree: a latest child sharing fewer landmarks than this fraction of the view's remaining ones
    # counts as sharing nothing (a new sibling, keeps the tree wide). 0: the paper (one shared
    # landmark splits the child). (float, [0.0, 1.0], read-only)
    tree_min_shared_view_fraction: 0.1
    # Tree: a latest inner child of which at least this fraction is shared is not split; its
    # unshared landmarks move down into its children and the view goes on into it. 1: the paper
    # (only a contained child is descended into). (float, [0.01, 1.0], read-only)
    tree_push_down_fraction: 0.7
    # Tree: pruning by level (prune_level, budget_strategy: levels) keeps the whole first and last
    # viewframe (start and goal). Stored in the map, so repeat honours it too. False: the paper.
    # (bool, read-only)
    tree_prune_keeps_ends: true
