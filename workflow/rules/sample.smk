# Stage rules: filled in by the stage's issue.


def sample_targets():
    return []
