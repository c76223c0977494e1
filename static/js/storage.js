// Web storage that may be refused: inside a frame of another site, a browser that blocks
// third-party cookies throws on every access to localStorage and sessionStorage. The page
// then keeps the values for its own lifetime; a reload asks for the consent again and
// POST /api/sessions resumes the same participant at the stored step.

function kept(name) {
  const memory = new Map();
  let store = null;
  try {
    store = window[name];
    store.getItem("calib:probe");
  } catch {
    store = null;
  }
  const attempt = (action, fallback) => {
    if (store) {
      try {
        return action(store);
      } catch {
        store = null;
      }
    }
    return fallback();
  };
  return {
    get: (key) => attempt((s) => s.getItem(key), () => memory.get(key) ?? null),
    set: (key, value) => {
      memory.set(key, value);
      attempt((s) => s.setItem(key, value), () => null);
    },
    remove: (key) => {
      memory.delete(key);
      attempt((s) => s.removeItem(key), () => null);
    },
  };
}

// This tab's (the session token) and this browser's (the direct participant's id, the
// consent already given, the marks of an estimate or probe not yet acknowledged).
export const tabStorage = kept("sessionStorage");
export const browserStorage = kept("localStorage");
