"""
Write files atomically: the one helper for bags' metadata.yaml, rig files and cell files.

Each text goes to a temporary file beside its path, is synced, optionally checked, and only
then renamed over the path (and the folder synced), so a reader finds the old file or the
whole new one, never a part, even after a crash or a full disk.
"""

import os
import secrets
import shutil
import tempfile


def write_files(files, check=None):
    """
    Write ``{path: text}`` all or nothing.

    ``check(path, tmp)`` (optional) is called for each written temporary file before any is
    renamed into place; what it raises propagates. On any error no path is touched and no
    temporary file is left.
    """
    temps = {}
    try:
        for path, text in files.items():
            folder, name = os.path.split(os.path.abspath(path))
            suffix = f'.{secrets.token_hex(4)}{os.path.splitext(name)[1]}'
            tmp = os.path.join(folder, f'.{name}{suffix}')
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies
            temps[path] = tmp
            with os.fdopen(fd, 'w', encoding='utf-8') as stream:
                stream.write(text)
                stream.flush()
                os.fsync(stream.fileno())
            if check is not None:
                check(path, tmp)
        for path, tmp in temps.items():
            os.replace(tmp, path)
            fsync_dir(os.path.dirname(os.path.abspath(path)))
        temps.clear()
    finally:
        for tmp in temps.values():
            try:
                os.remove(tmp)
            except OSError:
                pass


def write_text(path, text):
    """Write one text file atomically (see :func:`write_files`)."""
    write_files({path: text})


def fsync_dir(folder):
    """Sync a folder, so that a rename in it survives a crash."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def replace_bag_folder(target, name, write, prefix):
    """
    Write a bag folder ``name`` with ``write(path)`` beside ``target``, then swap it in.

    Refuses (SystemExit) to replace a ``target`` that exists and holds no ``metadata.yaml``
    (not a bag folder). Returns what ``write`` returned.
    """
    target = os.path.abspath(target)
    if os.path.exists(target) and not os.path.isfile(os.path.join(target, 'metadata.yaml')):
        raise SystemExit(f'{target} exists and is not a bag folder; not replacing it')
    parent = os.path.dirname(target)
    os.makedirs(parent, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=parent, prefix=prefix) as tmp:
        written = os.path.join(tmp, name)
        result = write(written)
        if os.path.exists(target):
            shutil.rmtree(target)
        os.replace(written, target)
    return result
