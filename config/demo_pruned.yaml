# The paper's level pruning (prune_level, budget_strategy: levels), as `ltmap demo` repeats it.
# An overlay: give it after the node's own file, e.g.
#   ros2 run ltmap_ros teach --ros-args --params-file <share>/config/teach.yaml \
#       --params-file <share>/config/demo_pruned.yaml -p map_path:=route.ltmap
#   ros2 run ltmap_ros repeat --ros-args --params-file <share>/config/repeat.yaml \
#       --params-file <share>/config/demo_pruned.yaml -p map_path:=route.ltmap
# (the later file wins; `ltmap teach BAG --params` and `ltmap repeat-sim --params` read it alone:
# what it does not set keeps its default). Why these values: with the paper's tree options camera
# images give a deep chain (depth 15-21) and a level cut deletes whole stretches of the route
# (issue 9: 0 of 12 level-pruned runs arrived). Tracking landmarks through the teach frames,
# storing only those seen in 3 frames or more, the two tree rules and keeping the route's ends
# make the tree 4-5 deep. On 100 m routes (6 seeds, both ways; docs/hierarchy.md) level 3 then
# kept 85-97 % of the entries and arrived 12/12, level 2 kept 44-54 % and arrived 5/12, level 1
# (7-14 %) 0/12; on the demo's 15 m route (seeds 1-3, ltmap repeat-sim) level 3 kept 68-95 % and
# arrived 6/6, level 2 kept 26-52 % and arrived 4/6. So prune_level is 3, a small cut. The teach
# options change the map, so teach with this file too; the repeat node cuts the loaded map to
# prune_level.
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
    min_track_frames: 3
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
    # How max_entries is kept: mixed (forget whole viewframes evenly along the route until 1.5
    # times the budget, then landmarks of every leaf), viewframes (forget whole viewframes evenly,
    # keeping the first and last; kept ones stay intact), levels (cut the deepest tree levels, the
    # paper; loses whole stretches of a route whose tree is a deep chain) or landmarks (keep every
    # viewframe, forget landmarks of the leaves). (string, one of
    # levels|viewframes|landmarks|mixed, live)
    budget_strategy: levels
repeat:
  ros__parameters:
    # Prune the loaded map to tree levels <= this before following it (root is 0). 0: the whole
    # map. (int, [0, 1000], read-only)
    prune_level: 3
    # How max_entries is met: mixed (forget whole viewframes evenly along the route until 1.5 times
    # the budget, then landmarks of every leaf), viewframes (forget whole viewframes evenly,
    # keeping the first and last), levels (cut the deepest tree levels, the paper) or landmarks
    # (keep every viewframe, forget landmarks of the leaves). (string, one of
    # levels|viewframes|landmarks|mixed, read-only)
    budget_strategy: levels
