"""One home per contract: topic names in vcs_ibvs/topics.py, atomic writes in vcs_ibvs/atomic."""

import ast
import glob
import os

import pytest
from vcs_ibvs import atomic, topics

pytestmark = pytest.mark.unit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# demos/ur_demo.py: being rewritten on another branch; its one literal goes with it
NOT_YET = {'vcs_ibvs/demos/ur_demo.py'}


def topic_names():
    """Return every topic name of vcs_ibvs.topics, the per-role ones for both roles."""
    names = {v for v in vars(topics).values() if isinstance(v, str) and v.startswith('/')}
    for role in topics.ROLES:
        names |= {f(role) for f in (topics.features, topics.visual_pose, topics.jacobian,
                                    topics.ground_truth, topics.ground_truth_corners)}
    for side in topics.SIDES:
        names |= {topics.camera_info(side)} | {topics.image(side, transport=t)
                                               for t in topics.IMAGE_SUFFIXES}
    return names


def string_constants(path):
    """Yield (line, value) of the string constants of a module that are not docstrings."""
    tree = ast.parse(open(path).read())
    docs = {id(n.body[0].value) for n in ast.walk(tree)
            if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
            and n.body and isinstance(n.body[0], ast.Expr)
            and isinstance(n.body[0].value, ast.Constant)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                and id(node) not in docs:
            yield node.lineno, node.value


def test_topic_names_are_spelled_only_in_the_topics_module():
    names = topic_names()
    files = (glob.glob(os.path.join(ROOT, 'vcs_ibvs', '**', '*.py'), recursive=True)
             + glob.glob(os.path.join(ROOT, 'launch', '*.py')))
    spelled = [f'{os.path.relpath(f, ROOT)}:{line}: {value!r}' for f in sorted(files)
               if os.path.relpath(f, ROOT) not in NOT_YET
               and not f.endswith(os.path.join('vcs_ibvs', 'topics.py'))
               for line, value in string_constants(f) if value in names]
    assert not spelled, 'write these as names of vcs_ibvs.topics:\n' + '\n'.join(spelled)


def test_an_atomic_write_refused_by_its_check_touches_nothing(tmp_path):
    (tmp_path / 'a.yaml').write_text('old\n')

    def refuse(path, tmp):
        if path.endswith('b.yaml'):
            assert open(tmp).read() == 'new b\n'
            raise ValueError('not a rig')
    with pytest.raises(ValueError, match='not a rig'):
        atomic.write_files({str(tmp_path / 'a.yaml'): 'new a\n',
                            str(tmp_path / 'b.yaml'): 'new b\n'}, check=refuse)
    assert os.listdir(tmp_path) == ['a.yaml'] and (tmp_path / 'a.yaml').read_text() == 'old\n'


def test_an_atomic_write_replaces_the_whole_file_with_the_umask_applied(tmp_path):
    path = tmp_path / 'metadata.yaml'
    path.write_text('a longer old text\n')
    atomic.write_text(str(path), 'new\n')
    mask = os.umask(0)
    os.umask(mask)
    assert os.listdir(tmp_path) == ['metadata.yaml'] and path.read_text() == 'new\n'
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask
