// Switching robot in one action: this robot's session closes (it holds: its operator
// gone) and the page opens the other robot's server with the same operator's
// credential, where the usual take-over rules apply (command by taking over, the arm
// on a fresh grip). The robots come from the station, through this robot's server.

// The address to go to for robot `name`, keeping this page's parameters (token, name).
export function switchTarget(fleet, name, here) {
  const robot = (fleet || []).find((r) => r.name === name);
  if (!robot) throw new Error(`no robot ${name} in the fleet`);
  if (!robot.url) throw new Error(`${name} gives no address for pages`);
  if (robot.lost) throw new Error(`${name} is lost`);
  const url = new URL(robot.url);
  url.search = new URL(here).search;
  return url.toString();
}

// One button per other robot, saying who commands it.
export function renderFleet(el, fleet, onSwitch) {
  if (!el) return;
  const key = JSON.stringify((fleet || []).map((r) => [r.name, r.commander, r.lost, !!r.url]));
  if (el.dataset.key === key) return;
  el.dataset.key = key;
  el.replaceChildren(...(fleet || []).filter((r) => r.url).map((r) => {
    const b = document.createElement('button');
    b.textContent = `to ${r.name}${r.lost ? ' (lost)' : ` (${r.commander || 'nobody'})`}`;
    b.disabled = !!r.lost;
    b.title = 'switch to this robot: this one holds, that one is taken by the usual rules';
    b.addEventListener('click', () => onSwitch(r.name));
    return b;
  }));
}
