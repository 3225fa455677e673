"""MuJoCo scenes in viser: model conversion, per-frame poses, ProtoGE markers."""
