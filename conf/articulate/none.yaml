# @package _global_
# No articulated fit: every instance keeps its rigid pose (see default.yaml).
