# Stage rules: filled in by the stage's issue.


def preprocess_targets():
    return []
